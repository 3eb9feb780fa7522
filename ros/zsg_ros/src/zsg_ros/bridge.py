"""The ROS 1 node `zsg_bridge`: a robot's RGB-D camera and captions in, zsg-serve's answers out
as the standard messages a grasp planner reads.

Subscribes (remap them in the launch file) to `image` (`sensor_msgs/Image`, or
`sensor_msgs/CompressedImage` with `~compressed`), `depth` (`sensor_msgs/Image`, 16UC1 mm or
32FC1 m, registered to the colour image) and `camera_info` (the depth camera's), synchronised
by approximate time, and to `caption` (`std_msgs/String`). Every synchronised frame goes to
zsg-serve over one WebSocket stream (the Python client's `zsg_client.Live`: newest frame only,
reconnecting). In `on_query` mode (the default, the paper's) a caption grounds the newest
frame; in `continuous` mode every frame is grounded with the last caption. Each answer is published on `~result`
(the answer as JSON), `~roi` (the best box), `~annotated` (the frame with its boxes), `~cloud`
(the best box's object as x y z rgb, in the depth image's frame and stamp), `~centroid`, `~pose`
(the object's oriented box: centre and rotation, z up along the plane it stands on) and
`~extent` (that box's lengths along its own axes). The action `~ground` (`zsg_ros/Ground`)
answers one phrase with all of these."""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from dataclasses import dataclass

import actionlib
import message_filters
import numpy as np
import rospy
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest
from std_msgs.msg import String
from zsg_client import models, ros
from zsg_client.client import bearer
from zsg_client.live import Live, Pending
from zsg_client.stream import Frame, Result

from zsg_ros.msg import GroundAction, GroundFeedback, GroundResult

# Frames kept for publishing their answers (headers, pixels): a few seconds at 30 Hz.
KEEP_FRAMES = 90


def nan_point(header) -> PointStamped:
    """A centroid that says "none": NaN in x, y and z (ROS's convention for no measurement)."""
    p = PointStamped(header=header)
    p.point.x = p.point.y = p.point.z = float("nan")
    return p


def nan_pose(header) -> tuple[PoseStamped, Vector3Stamped]:
    """A pose and extent that say "none" (NaN everywhere), as `nan_point` does."""
    pose, extent = PoseStamped(header=header), Vector3Stamped(header=header)
    o, q, v = pose.pose.position, pose.pose.orientation, extent.vector
    o.x = o.y = o.z = q.x = q.y = q.z = q.w = v.x = v.y = v.z = float("nan")
    return pose, extent


def oriented_box(header, box: models.OrientedBox) -> tuple[PoseStamped, Vector3Stamped]:
    """zsg-serve's `oriented_box` (centre, rotation as x y z w, extents) as ROS messages."""
    pose, extent = PoseStamped(header=header), Vector3Stamped(header=header)
    o, q, v = pose.pose.position, pose.pose.orientation, extent.vector
    o.x, o.y, o.z = (float(c) for c in box.centre)
    q.x, q.y, q.z, q.w = (float(c) for c in box.rotation)
    v.x, v.y, v.z = (float(c) for c in box.extents)
    return pose, extent


@dataclass
class Sent:
    """A frame sent to zsg-serve, kept to publish its answer with its own headers and pixels."""

    rgb_header: object
    depth_header: object | None
    pixels: np.ndarray | None  # RGB, for the annotated image (None: compressed, decoded when needed)
    compressed: bytes | None


@dataclass
class Answer:
    """One zsg-serve answer as ROS messages."""

    rois: list[RegionOfInterest]
    scores: list[float]
    confidences: list[float]
    cloud: PointCloud2 | None
    centroid: PointStamped | None
    pose: PoseStamped | None
    extent: Vector3Stamped | None


class Bridge:
    """The node's state: its parameters, the stream, the frames sent, the publishers."""

    def __init__(self) -> None:
        self.server = rospy.get_param("~server", "ws://127.0.0.1:8080/ws")
        self.mode = rospy.get_param("~mode", "on_query")
        if self.mode not in ("on_query", "continuous"):
            raise ValueError(f"~mode must be on_query or continuous, not {self.mode!r}")
        self.top_k = int(rospy.get_param("~top_k", 1))
        self.compressed = bool(rospy.get_param("~compressed", False))
        self.use_depth = bool(rospy.get_param("~use_depth", True))
        self.rgb_encoding = rospy.get_param("~rgb_encoding", "raw")
        if self.rgb_encoding not in ("raw", "jpeg", "png"):
            raise ValueError(f"~rgb_encoding must be raw, jpeg or png, not {self.rgb_encoding!r}")
        settings: dict[str, object] = {"mode": self.mode, "channel_order": "rgb", "top_k": self.top_k, "min_score": float(rospy.get_param("~min_score", 0.0))}
        settings["clouds"] = self.use_depth and bool(rospy.get_param("~clouds", True))
        if self.use_depth:
            settings["depth_scale"] = 1000.0  # ros.depth_units sends millimetres
        if rospy.has_param("~min_confidence"):
            settings["min_confidence"] = float(rospy.get_param("~min_confidence"))
        self.timeout_s = float(rospy.get_param("~timeout", 10.0))
        self.frames: OrderedDict[int, Sent] = OrderedDict()
        self.lock = threading.Lock()
        self.next_id = 0
        self.intrinsics: dict | None = None
        self.pub_result = rospy.Publisher("~result", String, queue_size=10)
        self.pub_roi = rospy.Publisher("~roi", RegionOfInterest, queue_size=10)
        self.pub_annotated = rospy.Publisher("~annotated", Image, queue_size=2)
        self.pub_cloud = rospy.Publisher("~cloud", PointCloud2, queue_size=2)
        self.pub_centroid = rospy.Publisher("~centroid", PointStamped, queue_size=10)
        self.pub_pose = rospy.Publisher("~pose", PoseStamped, queue_size=10)
        self.pub_extent = rospy.Publisher("~extent", Vector3Stamped, queue_size=10)
        self.link = Live(self.server, bearer(rospy.get_param("~api_key", "") or None), settings, self.on_result, self.log, self.timeout_s)
        rospy.on_shutdown(self.link.close)
        image_type = CompressedImage if self.compressed else Image
        image_topic = "image/compressed" if self.compressed else "image"
        if self.use_depth:
            subs = [message_filters.Subscriber(image_topic, image_type), message_filters.Subscriber("depth", Image), message_filters.Subscriber("camera_info", CameraInfo)]
            self.sync = message_filters.ApproximateTimeSynchronizer(subs, queue_size=10, slop=float(rospy.get_param("~slop", 0.05)))
            self.sync.registerCallback(self.on_frame)
        else:
            self.image_sub = rospy.Subscriber(image_topic, image_type, self.on_frame, queue_size=1, buff_size=1 << 24)
        self.caption_sub = rospy.Subscriber("caption", String, self.on_caption, queue_size=10)
        self.action = actionlib.SimpleActionServer("~ground", GroundAction, execute_cb=self.on_goal, auto_start=False)
        self.action.start()
        rospy.loginfo(f"zsg_bridge: {self.mode} mode, streaming to {self.server}")

    @staticmethod
    def log(level: str, text: str) -> None:
        {"debug": rospy.logdebug, "info": rospy.loginfo, "warn": rospy.logwarn}.get(level, rospy.loginfo)(f"zsg_bridge: {text}")

    # ------------------------------------------------------------------ frames in

    def on_frame(self, image, depth: Image | None = None, info: CameraInfo | None = None) -> None:
        try:
            frame, sent = self.encode(image, depth)
        except ros.UnsupportedImage as e:
            rospy.logwarn_throttle(10, f"zsg_bridge: frame not sent: {e}")
            return
        if info is not None:
            k = ros.intrinsics(info)
            if k != self.intrinsics:
                self.intrinsics = k
                self.link.configure(intrinsics=k)
        with self.lock:
            fid = self.next_id
            self.next_id += 1
            self.frames[fid] = sent
            while len(self.frames) > KEEP_FRAMES:
                self.frames.popitem(last=False)
        self.link.send_frame(frame, frame_id=fid, timestamp_us=image.header.stamp.to_nsec() // 1000)

    def encode(self, image, depth: Image | None) -> tuple[Frame, Sent]:
        """The frame as the client sends it (colour raw or encoded, depth in millimetres), and what
        is kept of it."""
        if self.compressed:
            ros.check_compressed(image.format)
            pixels, compressed = None, bytes(image.data)
            rgb: np.ndarray | bytes = compressed
        else:
            pixels, compressed = ros.rgb_pixels(image), None
            rgb = pixels if self.rgb_encoding == "raw" else self.encode_rgb(pixels)
        sent = Sent(image.header, depth.header if depth is not None else None, pixels, compressed)
        return (rgb, ros.depth_units(depth)[0]) if depth is not None else rgb, sent

    def encode_rgb(self, pixels: np.ndarray) -> bytes:
        import cv2  # only for jpeg / png sending

        ok, buf = cv2.imencode(".jpg" if self.rgb_encoding == "jpeg" else ".png", pixels[:, :, ::-1])
        if not ok:
            raise ros.UnsupportedImage("the frame could not be encoded")
        return buf.tobytes()

    # ------------------------------------------------------------------ phrases in

    def on_caption(self, msg: String) -> None:
        if msg.data.strip():
            self.link.ask(msg.data)

    def on_goal(self, goal) -> None:
        pending = self.link.ask(goal.phrase, goal.top_k or None)
        self.action.publish_feedback(GroundFeedback(state="sent"))
        while not pending.wait(0.05):
            if self.action.is_preempt_requested() or rospy.is_shutdown():
                self.action.set_preempted(text="preempted before zsg-serve answered")
                return
        if pending.result is None:
            self.action.set_aborted(text=str(pending.error or "no answer"))
            return
        a = self.answer(pending.result)
        res = GroundResult(found=pending.result.answer.found, boxes=a.rois, scores=a.scores, confidences=a.confidences, json=json.dumps(pending.result.raw))
        if a.cloud is not None:
            res.cloud = a.cloud
        # No point a client could reach for: NaN, not the camera's origin, when there is no cloud.
        res.centroid = a.centroid if a.centroid is not None else nan_point(res.cloud.header)
        res.pose, res.extent = (a.pose, a.extent) if a.pose is not None and a.extent is not None else nan_pose(res.cloud.header)
        self.action.set_succeeded(res)

    # ------------------------------------------------------------------ answers out

    def answer(self, result: Result) -> Answer:
        """The ROS messages of one answer, with the headers of the frame it answers."""
        with self.lock:
            sent = self.frames.get(result.frame_id)
        boxes, size = result.answer.boxes, result.answer.image
        rois = [region(*ros.roi(b, size.width, size.height)) for b in boxes]
        scores = [float(b.score) for b in boxes]
        confidences = [float(b.confidence) for b in boxes if b.confidence is not None]
        cloud = centroid = pose = extent = None
        header = (sent.depth_header or sent.rgb_header) if sent is not None else None
        if result.cloud is not None and header is not None:
            xyz, rgb = result.cloud
            fields = [PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1) for n, o in ros.cloud_fields()]
            cloud = PointCloud2(header=header, height=1, width=len(xyz), fields=fields, is_bigendian=False, point_step=16, row_step=16 * len(xyz), data=ros.cloud_bytes(xyz, rgb), is_dense=True)
        best = boxes[0].cloud if boxes else None
        if best is not None and header is not None:
            centroid = PointStamped(header=header)
            centroid.point.x, centroid.point.y, centroid.point.z = (float(v) for v in best.centroid)
            if best.oriented_box is not None:
                pose, extent = oriented_box(header, best.oriented_box)
        return Answer(rois, scores, confidences, cloud, centroid, pose, extent)

    def on_result(self, result: Result, _pending: Pending | None) -> None:
        """Publishes every answer, whether a caption, a goal or continuous mode asked for it."""
        a = self.answer(result)
        self.pub_result.publish(String(json.dumps(result.raw)))
        if a.rois:
            self.pub_roi.publish(a.rois[0])
        if a.cloud is not None:
            self.pub_cloud.publish(a.cloud)
        if a.centroid is not None:
            self.pub_centroid.publish(a.centroid)
        if a.pose is not None and a.extent is not None:
            self.pub_pose.publish(a.pose)
            self.pub_extent.publish(a.extent)
        if self.pub_annotated.get_num_connections() > 0:
            self.publish_annotated(result)

    def publish_annotated(self, result: Result) -> None:
        with self.lock:
            sent = self.frames.get(result.frame_id)
        if sent is None:
            return
        pixels = sent.pixels
        if pixels is None and sent.compressed is not None:
            import cv2

            bgr = cv2.imdecode(np.frombuffer(sent.compressed, np.uint8), cv2.IMREAD_COLOR)
            pixels = None if bgr is None else bgr[:, :, ::-1]
        if pixels is None:
            return
        out = ros.annotate(pixels, result.answer.boxes)
        h, w = out.shape[:2]
        self.pub_annotated.publish(Image(header=sent.rgb_header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=np.ascontiguousarray(out).tobytes()))


def region(x: int, y: int, width: int, height: int) -> RegionOfInterest:
    """A RegionOfInterest by name (its fields run x, y, height, width)."""
    return RegionOfInterest(x_offset=x, y_offset=y, width=width, height=height, do_rectify=False)


def main() -> None:
    rospy.init_node("zsg_bridge")
    Bridge()
    rospy.spin()
