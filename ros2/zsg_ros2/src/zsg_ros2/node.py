"""The ROS 2 node `zsg`: a robot's RGB-D camera and captions in over DDS, zsg-serve's answers out
as the standard ROS 2 messages, with no ROS 2 installation (Cyclone DDS speaks the wire).

Subscribes to `image` (`sensor_msgs/Image` rgb8 / bgr8 / rgba8 / bgra8 / mono8, or
`sensor_msgs/CompressedImage` on `image/compressed` with `-p compressed:=true`), `depth`
(16UC1 millimetres or 32FC1 metres), `camera_info`, paired by approximate time, and `~/caption`
(`std_msgs/String`). Frames stream to zsg-serve on the Python client's `Live` stream (newest
frame only, reconnecting). Each answer is published on `~/detections`
(`vision_msgs/Detection2DArray`: the phrase as each hypothesis' class id, the confidence as its
score; empty when nothing is found), `~/found` (`std_msgs/Bool`), `~/cloud`
(`sensor_msgs/PointCloud2`, x y z rgb; empty when nothing is found), `~/pose`
(`geometry_msgs/PoseStamped`, the oriented box) and `~/extent` (`geometry_msgs/Vector3Stamped`);
the service `~/ground` (`zsg_interfaces/srv/Ground`) answers one phrase with the same."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from cyclonedds.core import Listener
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from zsg_client import ros
from zsg_client.client import bearer, stream_url
from zsg_client.live import Live, Pending
from zsg_client.stream import Frame, Result

from . import idl, names
from .pairing import Pairing

# Frames kept to publish their answers with their own headers: a few seconds at 30 Hz.
KEEP_FRAMES = 90

# Each parameter's default and what it is for (`zsg-ros2 --help` prints them).
PARAMETERS: dict[str, tuple[object, str]] = {
    "server": ("http://127.0.0.1:8080", "zsg-serve's address (http(s):// or ws(s)://…/ws)"),
    "api_key": ("", "the grounding key (ZSG_API_KEY), when the server asks for one"),
    "mode": ("on_query", "or continuous: every frame grounded with the last caption"),
    "top_k": (1, "boxes per answer"),
    "min_confidence": (-1.0, "below 0: the bundle's own threshold"),
    "clouds": (True, "publish the object's cloud, pose and extent (with depth)"),
    "use_depth": (True, "pair images with depth and camera info; false for a colour-only camera"),
    "compressed": (False, "subscribe to image/compressed (JPEG or PNG) instead of image"),
    "slop": (0.05, "seconds between image, depth and camera info stamps in one set"),
    "sensor_qos": ("best_effort", "camera topics, as ROS 2's sensor-data profile (or reliable)"),
    "result_qos": ("reliable", "captions, answers and the service (or best_effort)"),
    "frame_id": ("", "replaces the frame id of everything published (empty keeps the image's)"),
    "timeout": (10.0, "seconds before a phrase with no answer fails"),
    "receive_buffer_mib": (4, "the DDS socket receive buffer asked for (Cyclone's default drops 640×480 frame sets with 32FC1 depth, about 2 MiB each)"),
}
DEFAULTS = {k: v for k, (v, _) in PARAMETERS.items()}
# Images without a depth frame for this long: the camera has none (or it is not remapped), and
# the colour images are grounded alone.
DEPTH_GRACE_S = 2.0


def usage() -> str:
    """`zsg-ros2 --help`: how to run it, and every parameter with its default."""
    lines = ["usage: zsg-ros2 [--ros-args [-r FROM:=TO ...] [-p NAME:=VALUE ...]]", "", "parameters (-p NAME:=VALUE):"]
    lines += [f"  {k:20s} {v!r:28s} {why}" for k, (v, why) in PARAMETERS.items()]
    lines += ["", "topics: image (or image/compressed), depth, camera_info, ~/caption in; ~/detections, ~/found, ~/cloud, ~/pose, ~/extent out; service ~/ground"]
    return "\n".join(lines)


def receive_buffer(mib: int, log: Any) -> None:
    """Asks Cyclone DDS for a socket receive buffer of `mib` MiB (its default, 1 MiB, drops large
    depth frames, and the answers go stale), unless CYCLONEDDS_URI configures Cyclone already;
    says so when the OS caps buffers below it (net.core.rmem_max)."""
    if os.environ.get("CYCLONEDDS_URI"):
        log("info", f"CYCLONEDDS_URI is set: its SocketReceiveBufferSize applies (this node would ask for {mib} MiB)")
        return
    os.environ["CYCLONEDDS_URI"] = f'<CycloneDDS><Domain Id="any"><Internal><SocketReceiveBufferSize min="default" max="{mib}MiB"/></Internal></Domain></CycloneDDS>'
    try:
        cap = int(Path("/proc/sys/net/core/rmem_max").read_text())
    except (OSError, ValueError):
        return
    if cap < mib << 20:
        log(
            "warn",
            f"the OS caps socket receive buffers at {cap / (1 << 20):.2f} MiB (net.core.rmem_max), below the {mib} MiB this node asks for: large frames (32FC1 depth) will be dropped and answers go stale; raise it with sudo sysctl -w net.core.rmem_max={mib << 20}",
        )


# DDS QoS policy ids (DDS 1.4, table 2.2.3) named in the log when a peer's QoS does not match.
POLICY_NAMES = {2: "durability", 4: "deadline", 5: "latency budget", 6: "ownership", 8: "liveliness", 11: "reliability", 12: "destination order", 13: "history", 23: "data representation"}


def qos(kind: str, depth: int) -> Qos:
    """`best_effort` or `reliable`, keep last `depth`, volatile, classic CDR (as ROS 2 sends it)."""
    reliability = Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)) if kind == "reliable" else Policy.Reliability.BestEffort
    return Qos(reliability, Policy.History.KeepLast(depth), Policy.Durability.Volatile, Policy.DataRepresentation(use_cdrv0_representation=True))


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class Sent:
    """A frame sent to zsg-serve, kept to publish its answer with its own headers."""

    image_header: Any
    depth_header: Any | None


class Node:
    """The node's state: parameters, the DDS entities, the stream, the frames sent."""

    def __init__(self, args: names.RosArgs, log_stream: Any = sys.stderr) -> None:
        unknown = set(args.params) - set(DEFAULTS)
        if unknown:
            raise names.ArgumentError(f"unknown parameter(s) {', '.join(sorted(unknown))}: this node takes {', '.join(DEFAULTS)} (zsg-ros2 --help says what each is)")
        self.args, self.log_stream = args, log_stream
        self.p = {**DEFAULTS, **args.params}
        for key in ("sensor_qos", "result_qos"):
            if self.p[key] not in ("best_effort", "reliable"):
                raise names.ArgumentError(f"-p {key} takes best_effort or reliable, not {self.p[key]!r}")
        if self.p["mode"] not in ("on_query", "continuous"):
            raise names.ArgumentError(f"-p mode takes on_query or continuous, not {self.p['mode']!r}")
        self.name = names.resolve("~", args.namespace, args.node).rstrip("/") or "/"
        receive_buffer(int(self.p["receive_buffer_mib"]), self.log)
        self.dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
        self.lock = threading.Lock()
        self.frames: OrderedDict[int, Sent] = OrderedDict()
        self.next_id = 0
        self.intrinsics: dict[str, float] | None = None
        self.pairing = Pairing(float(self.p["slop"]))
        # When a depth frame last came, and when images began coming without one.
        self.depth_at: float | None = None
        self.alone_since: float | None = None
        self.said_alone = False
        self.topics: dict[str, Topic] = {}
        result_qos, sensor_qos = str(self.p["result_qos"]), str(self.p["sensor_qos"])
        self.rosout = self._writer(
            "/rosout",
            "rcl_interfaces/Log",
            Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(1000), Policy.Durability.TransientLocal, Policy.DataRepresentation(use_cdrv0_representation=True)),
        )
        self.pub = {
            "detections": self._writer("~/detections", "vision_msgs/Detection2DArray", qos(result_qos, 10)),
            "found": self._writer("~/found", "std_msgs/Bool", qos(result_qos, 10)),
            "cloud": self._writer("~/cloud", "sensor_msgs/PointCloud2", qos(result_qos, 2)),
            "pose": self._writer("~/pose", "geometry_msgs/PoseStamped", qos(result_qos, 10)),
            "extent": self._writer("~/extent", "geometry_msgs/Vector3Stamped", qos(result_qos, 10)),
        }
        settings: dict[str, Any] = {"mode": self.p["mode"], "channel_order": "rgb", "top_k": int(self.p["top_k"]), "clouds": bool(self.p["use_depth"] and self.p["clouds"])}
        if self.p["use_depth"]:
            settings["depth_scale"] = 1000.0  # ros.depth_units sends millimetres
        if float(self.p["min_confidence"]) >= 0:
            settings["min_confidence"] = float(self.p["min_confidence"])
        self.link = Live(stream_url(str(self.p["server"])), bearer(str(self.p["api_key"]) or None), settings, self.on_result, self.log, float(self.p["timeout"]))
        self.readers = []
        image_name, image_type = ("image/compressed", "sensor_msgs/CompressedImage") if self.p["compressed"] else ("image", "sensor_msgs/Image")
        if self.p["use_depth"]:
            self._reader(image_name, image_type, qos(sensor_qos, 5), lambda m: self.on_part("image", m))
            self._reader("depth", "sensor_msgs/Image", qos(sensor_qos, 5), lambda m: self.on_part("depth", m))
            self._reader("camera_info", "sensor_msgs/CameraInfo", qos(sensor_qos, 5), lambda m: self.on_part("camera_info", m))
        else:
            self._reader(image_name, image_type, qos(sensor_qos, 5), lambda m: self.on_frame(m, None, None))
        self._reader("~/caption", "std_msgs/String", qos(result_qos, 10), self.on_caption)
        self._service("~/ground", "zsg_interfaces/srv/Ground")
        self.log("info", f"{self.p['mode']} mode, streaming to {self.link.url} (ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')})")

    # ------------------------------------------------------------------ DDS entities

    def _topic(self, fqn_dds: str, cls: type) -> Topic:
        if fqn_dds not in self.topics:
            self.topics[fqn_dds] = Topic(self.dp, fqn_dds, cls)
        return self.topics[fqn_dds]

    def _writer(self, name: str, type_name: str, q: Qos) -> DataWriter:
        fqn = names.remapped(name, self.args)
        node = self

        class Mismatch(Listener):
            def on_offered_incompatible_qos(self, _writer: Any, status: Any) -> None:
                node.qos_mismatch(fqn, "subscription", "publisher", status)

        return DataWriter(self.dp, self._topic(names.topic(fqn), idl.message(type_name)), qos=q, listener=Mismatch())

    def _reader(self, name: str, type_name: str, q: Qos, on_message: Any) -> DataReader:
        fqn = names.remapped(name, self.args)
        node = self

        class Taker(Listener):
            def on_data_available(self, reader: Any) -> None:
                for sample in reader.take(N=16):
                    try:
                        on_message(sample)
                    except Exception as e:  # one bad message must not stop the node
                        node.log("warn", f"{fqn}: message not used ({e})")

            def on_requested_incompatible_qos(self, _reader: Any, status: Any) -> None:
                node.qos_mismatch(fqn, "publisher", "subscription", status)

        reader = DataReader(self.dp, self._topic(names.topic(fqn), idl.message(type_name)), qos=q, listener=Taker())
        self.readers.append(reader)
        return reader

    def _service(self, name: str, type_name: str) -> None:
        fqn = names.remapped(name, self.args)
        request_type, reply_type = idl.service(type_name)
        rq, rr = names.service_topics(fqn)
        q = qos("reliable", 10)
        self.reply_type = reply_type
        self.replies = DataWriter(self.dp, Topic(self.dp, rr, reply_type), qos=q)
        node = self

        class Requests(Listener):
            def on_data_available(self, reader: Any) -> None:
                for request in reader.take(N=16):
                    threading.Thread(target=node.on_request, args=(request,), daemon=True).start()

        self.readers.append(DataReader(self.dp, Topic(self.dp, rq, request_type), qos=q, listener=Requests()))

    def qos_mismatch(self, fqn: str, other: str, mine: str, status: Any) -> None:
        policy = POLICY_NAMES.get(int(status.last_policy_id), f"policy {status.last_policy_id}")
        hint = "-p sensor_qos:=… / -p result_qos:=… (best_effort or reliable)"
        self.log(
            "warn", f"QoS mismatch on {fqn}: a {other} there is incompatible with this node's {mine} on {policy} ({status.total_count} so far); nothing flows between them until one changes: {hint}"
        )

    # ------------------------------------------------------------------ log

    def log(self, level: str, text: str) -> None:
        """Says it on stderr as ROS 2 does, and on /rosout."""
        now = time.time()
        code = {"debug": 10, "info": 20, "warn": 30, "error": 40}.get(level, 20)
        tag = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR"}[code]
        print(f"[{tag}] [{now:.9f}] [{self.name.lstrip('/').replace('/', '.')}]: {text}", file=self.log_stream, flush=True)
        if code >= 20 and hasattr(self, "rosout"):
            Time = idl.message("builtin_interfaces/Time")
            msg = idl.new(idl.message("rcl_interfaces/Log"), stamp=Time(sec=int(now), nanosec=int((now % 1) * 1e9)), level=code, name=self.name.lstrip("/").replace("/", "."), msg=text)
            self.rosout.write(msg)

    # ------------------------------------------------------------------ frames in

    def on_part(self, kind: str, msg: Any) -> None:
        now = time.monotonic()
        if kind == "depth":
            self.depth_at, self.alone_since = now, None
        paired = self.pairing.add(kind, stamp_ns(msg.header), msg)
        if paired is not None:
            self.on_frame(*paired)
        elif kind == "image" and (self.depth_at is None or now - self.depth_at > DEPTH_GRACE_S):
            # Images without depth: after a grace, grounded alone (answers without clouds), and said.
            self.alone_since = self.alone_since or now
            if now - self.alone_since >= DEPTH_GRACE_S:
                if not self.said_alone:
                    self.said_alone = True
                    depth, info = names.remapped("depth", self.args), names.remapped("camera_info", self.args)
                    self.log(
                        "warn",
                        f"images arrive but nothing has come on {depth} for {DEPTH_GRACE_S:g} s: grounding the colour images alone (no clouds) until it does; for a camera without depth run with -p use_depth:=false (or remap depth and {info})",
                    )
                self.on_frame(msg, None, None)

    def on_frame(self, image: Any, depth: Any | None, info: Any | None) -> None:
        if info is not None:
            k = ros.intrinsics(info)
            if k != self.intrinsics:
                self.intrinsics = k
                self.link.configure(intrinsics=k)
        if self.p["compressed"]:
            ros.check_compressed(image.format)
            rgb: np.ndarray | bytes = bytes(image.data)
        else:
            rgb = ros.rgb_pixels(image)
        frame: Frame = (rgb, ros.depth_units(depth)[0]) if depth is not None else rgb
        with self.lock:
            fid = self.next_id
            self.next_id += 1
            self.frames[fid] = Sent(image.header, depth.header if depth is not None else None)
            while len(self.frames) > KEEP_FRAMES:
                self.frames.popitem(last=False)
        self.link.send_frame(frame, frame_id=fid, timestamp_us=stamp_ns(image.header) // 1000)

    def on_caption(self, msg: Any) -> None:
        if msg.data.strip():
            self.link.ask(msg.data)

    # ------------------------------------------------------------------ answers out

    def messages(self, result: Result) -> dict[str, Any]:
        """The ROS 2 messages of one answer, with the headers of the frame it answers."""
        with self.lock:
            sent = self.frames.get(result.frame_id)
        override = str(self.p["frame_id"])

        def header(h: Any) -> Any:
            return idl.message("std_msgs/Header")(stamp=h.stamp, frame_id=override or h.frame_id)

        image_header = header(sent.image_header) if sent is not None else None
        depth_header = header(sent.depth_header) if sent is not None and sent.depth_header is not None else image_header
        a = result.answer
        found = a.found and bool(a.boxes)
        out: dict[str, Any] = {"found": idl.new(idl.message("std_msgs/Bool"), data=found)}
        detections = []
        if found:
            for i, b in enumerate(a.boxes):
                hypothesis = idl.new(idl.message("vision_msgs/ObjectHypothesis"), class_id=a.query, score=float(b.confidence if b.confidence is not None else b.score))
                centre = idl.new(idl.message("vision_msgs/Pose2D"), position=idl.new(idl.message("vision_msgs/Point2D"), x=(b.x1 + b.x2) / 2, y=(b.y1 + b.y2) / 2))
                bbox = idl.new(idl.message("vision_msgs/BoundingBox2D"), center=centre, size_x=b.x2 - b.x1, size_y=b.y2 - b.y1)
                results = [idl.new(idl.message("vision_msgs/ObjectHypothesisWithPose"), hypothesis=hypothesis)]
                detections.append(idl.new(idl.message("vision_msgs/Detection2D"), header=image_header, results=results, bbox=bbox, id=str(i)))
        if image_header is None:  # a frame too old to be kept: its headers are gone
            return out
        out["detections"] = idl.new(idl.message("vision_msgs/Detection2DArray"), header=image_header, detections=detections)
        if sent is not None and sent.depth_header is not None:
            xyz, rgb = result.cloud if (found and result.cloud is not None) else (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
            PointField = idl.message("sensor_msgs/PointField")
            fields = [idl.new(PointField, name=n, offset=o, datatype=7, count=1) for n, o in ros.cloud_fields()]
            out["cloud"] = idl.new(
                idl.message("sensor_msgs/PointCloud2"),
                header=depth_header,
                height=1,
                width=len(xyz),
                fields=fields,
                point_step=16,
                row_step=16 * len(xyz),
                data=ros.cloud_bytes(xyz, rgb),
                is_dense=True,
            )
        best = a.boxes[0].cloud if found else None
        if best is not None and best.oriented_box is not None:
            box = best.oriented_box
            P, Q, V = (idl.message(n) for n in ("geometry_msgs/Point", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"))
            pose = idl.new(idl.message("geometry_msgs/Pose"), position=P(*map(float, box.centre)), orientation=Q(*map(float, box.rotation)))
            out["pose"] = idl.new(idl.message("geometry_msgs/PoseStamped"), header=depth_header, pose=pose)
            out["extent"] = idl.new(idl.message("geometry_msgs/Vector3Stamped"), header=depth_header, vector=V(*map(float, box.extents)))
        return out

    def on_result(self, result: Result, _pending: Pending | None) -> None:
        """Publishes every answer, whether a caption, the service or continuous mode asked for it."""
        for topic, msg in self.messages(result).items():
            self.pub[topic].write(msg)

    def on_request(self, request: Any) -> None:
        pending = self.link.ask(request.phrase, int(request.top_k) or None)
        values: dict[str, Any] = {"client_guid": request.client_guid, "sequence_number": request.sequence_number}
        if pending.wait(float(self.p["timeout"]) + 1) and pending.result is not None:
            m = self.messages(pending.result)
            values.update({k: m[k] for k in ("detections", "cloud", "pose", "extent") if k in m})
            values.update(found=m["found"].data, json=json.dumps(pending.result.raw))
        else:
            values.update(found=False, json=json.dumps({"error": str(pending.error or "no answer")}))
        self.replies.write(idl.new(self.reply_type, **values))

    def close(self) -> None:
        self.link.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    before_ros_args = argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv
    if "-h" in before_ros_args or "--help" in before_ros_args:
        print(usage())
        return 0
    try:
        node = Node(names.parse(argv, "zsg"))
    except names.ArgumentError as e:
        print(f"zsg_ros2: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    node.close()
    return 0
