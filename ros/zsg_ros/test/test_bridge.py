"""The bridge node against a real roscore and a real `zsg serve` on the default model: a
publisher plays `zsg synth` frames (colour, depth, camera info) at 30 Hz; captions and action
goals are answered with what `POST /ground` answers on the same frame (boxes, and a PointCloud2
holding the PLY's points); a later caption grounds a later frame; after zsg-serve restarts the
node reconnects and answers again. It prints the caption-to-result latency (p50 / p95)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
ZSG = os.environ.get("ZSG_BIN", str(ROOT / "target" / "release" / "zsg"))
NODE = ROOT / "ros" / "zsg_ros" / "nodes" / "zsg_bridge"
FPS = 30.0

sys.path.insert(0, str(ROOT / "tools"))
import zsg_process  # noqa: E402
from zsg_process import free_port  # noqa: E402


def start_server(port: int) -> subprocess.Popen:
    return zsg_process.start_server(ZSG, port, ROOT / "models" / "zsg-lite-synth")


def post_ground(base: str, rgb: Path, depth: Path, k: dict, query: str, fmt: str = "json", top_k: int = 1) -> bytes:
    """POST /ground with curl (multipart), as a user would."""
    fields = ["-F", f"image=@{rgb}", "-F", f"depth=@{depth}", "-F", f"query={query}", "-F", f"top_k={top_k}"] + [a for key, v in k.items() for a in ("-F", f"{key}={v}")]
    out = subprocess.run(["curl", "-sS", "-f", *fields, f"{base}/ground?format={fmt}"], check=True, capture_output=True)
    return out.stdout


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    """roscore on a free port, this process a node of it."""
    tmp = tmp_path_factory.mktemp("ros")
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp), ROS_LOG_DIR=str(tmp / "log"))
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")})
    core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    import rosgraph

    for _ in range(200):
        if rosgraph.is_master_online():
            break
        time.sleep(0.1)
    else:
        pytest.fail("roscore did not come up")
    import rospy

    rospy.init_node("zsg_bridge_test", anonymous=True, disable_signals=True)
    yield env
    rospy.signal_shutdown("test over")
    os.killpg(core.pid, signal.SIGINT)
    core.wait(timeout=20)


class Player:
    """Publishes frames of a few rendered scenes at 30 Hz, remembering which stamp showed which."""

    def __init__(self, scenes: list[dict]) -> None:
        import rospy
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import Header

        self.rospy, self.Image, self.CameraInfo, self.Header = rospy, Image, CameraInfo, Header
        self.scenes = scenes
        self.pubs = [
            rospy.Publisher(t, c, queue_size=2) for t, c in (("/camera/rgb/image_raw", Image), ("/camera/depth_registered/image_raw", Image), ("/camera/depth_registered/camera_info", CameraInfo))
        ]
        self.shown: dict[int, int] = {}  # stamp (ns) -> scene index
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def messages(self, i: int, stamp):
        s = self.scenes[i]
        h, w = s["rgb"].shape[:2]
        header = self.Header(stamp=stamp, frame_id="camera_rgb_optical_frame")
        img = self.Image(header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=s["rgb"].tobytes())
        dheader = self.Header(stamp=stamp, frame_id="camera_depth_optical_frame")
        depth = self.Image(header=dheader, height=h, width=w, encoding="16UC1", is_bigendian=0, step=w * 2, data=s["depth"].astype("<u2").tobytes())
        k = s["k"]
        info = self.CameraInfo(header=dheader, height=h, width=w, K=[k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1])
        return img, depth, info

    def run(self) -> None:
        n = 0
        start = time.monotonic()
        while not self.stop.is_set():
            stamp = self.rospy.Time.now()
            i = n % len(self.scenes)
            self.shown[stamp.to_nsec()] = i
            for pub, msg in zip(self.pubs, self.messages(i, stamp)):
                pub.publish(msg)
            n += 1
            time.sleep(max(0.0, start + n / FPS - time.monotonic()))


class Listener:
    """Everything the node publishes, in order of arrival, with the arrival time."""

    def __init__(self) -> None:
        import rospy
        from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
        from sensor_msgs.msg import Image, PointCloud2, RegionOfInterest
        from std_msgs.msg import String

        self.cv = threading.Condition()
        self.got: dict[str, list] = {"result": [], "cloud": [], "roi": [], "centroid": [], "pose": [], "extent": [], "annotated": []}
        from rosgraph_msgs.msg import Log

        topics = (("result", String), ("cloud", PointCloud2), ("roi", RegionOfInterest), ("centroid", PointStamped), ("pose", PoseStamped), ("extent", Vector3Stamped), ("annotated", Image))
        for name, cls in topics:
            rospy.Subscriber(f"/zsg_bridge/{name}", cls, self.on(name), queue_size=50, buff_size=1 << 24)
        self.got["log"] = []
        rospy.Subscriber("/rosout_agg", Log, lambda m: m.name == "/zsg_bridge" and self.on("log")(m.msg), queue_size=100)

    def on(self, name: str):
        def cb(msg) -> None:
            with self.cv:
                self.got[name].append((time.monotonic(), msg))
                self.cv.notify_all()

        return cb

    def wait(self, name: str, count: int, timeout: float = 30.0) -> list:
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.got[name]) >= count, timeout), f"{name}: {len(self.got[name])} of {count} after {timeout} s"
            return list(self.got[name])


def cloud_points(answer: dict) -> int:
    """Points in the best box's cloud (0: nothing found, or no cloud)."""
    return answer["boxes"][0].get("cloud", {}).get("points", 0) if answer["boxes"] else 0


def load_scenes(data: Path) -> tuple[list[dict], list[dict]]:
    samples = [json.loads(line) for line in (data / "samples.jsonl").read_text().splitlines()]
    scenes, seen = [], set()
    for s in samples:
        if s["image"] in seen:
            continue
        seen.add(s["image"])
        rgb = cv2.imread(str(data / s["image"]), cv2.IMREAD_COLOR)[:, :, ::-1].copy()
        depth = cv2.imread(str(data / s["depth"]), cv2.IMREAD_UNCHANGED)
        scenes.append({"rgb": rgb, "depth": depth, "k": s["intrinsics"], "rgb_path": data / s["image"], "depth_path": data / s["depth"]})
    return scenes, samples


def test_the_bridge_answers_captions_and_goals_as_post_ground_does_and_survives_a_restart(ros, tmp_path) -> None:
    import actionlib
    import rospy
    from std_msgs.msg import String
    from zsg_client import ply
    from zsg_client import ros as convert
    from zsg_client.models import Box, from_json
    from zsg_ros.msg import GroundAction, GroundGoal

    data = tmp_path / "scenes"
    subprocess.run([ZSG, "synth", "--out", str(data), "--scenes", "6", "--seed", "31"], check=True, capture_output=True)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(port)
    node = None
    try:
        all_scenes, samples = load_scenes(data)
        # A phrase whose best box has a cloud in the scenes played (asked of the API first, so
        # that the cloud path is exercised whatever the model).
        query, played = None, []
        for s in samples:
            hits = [sc for sc in all_scenes if cloud_points(json.loads(post_ground(base, sc["rgb_path"], sc["depth_path"], sc["k"], s["query"]))) >= 100]
            if len(hits) >= 2:
                query, played = s["query"], hits[:3]
                break
        assert query is not None, "no phrase has clouds in two scenes"
        env = dict(ros, PYTHONPATH=os.environ.get("PYTHONPATH", ""))
        remaps = ["image:=/camera/rgb/image_raw", "depth:=/camera/depth_registered/image_raw", "camera_info:=/camera/depth_registered/camera_info", "caption:=/zsg/caption"]
        node = subprocess.Popen([sys.executable, str(NODE), f"_server:=ws://127.0.0.1:{port}/ws", "__name:=zsg_bridge", *remaps], env=env, start_new_session=True)
        listener = Listener()
        player = Player(played)
        caption = rospy.Publisher("/zsg/caption", String, queue_size=10)
        player.thread.start()
        deadline = time.time() + 30
        while (caption.get_num_connections() == 0 or player.pubs[0].get_num_connections() == 0) and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # the node's stream is open and frames are flowing

        def ask(phrase: str, n: int) -> tuple[dict, float]:
            t0 = time.monotonic()
            caption.publish(String(phrase))
            t, msg = listener.wait("result", n)[n - 1]
            return json.loads(msg.data), t - t0

        def check(result: dict, cloud_msg) -> dict:
            """The node's answer equals POST /ground's on the frame it grounded (which it returns)."""
            stamp_ns = result["timestamp_us"] * 1000
            scene = played[player.shown[min(player.shown, key=lambda s: abs(s - stamp_ns))]]
            api = json.loads(post_ground(base, scene["rgb_path"], scene["depth_path"], scene["k"], result["query"], top_k=len(result["boxes"])))
            assert len(result["boxes"]) == len(api["boxes"])
            for got, want in zip(result["boxes"], api["boxes"]):
                assert all(abs(got[c] - want[c]) < 1e-3 for c in ("x1", "y1", "x2", "y2", "score")), (got, want)
            want_xyz, want_rgb = ply.read(post_ground(base, scene["rgb_path"], scene["depth_path"], scene["k"], result["query"], "ply"))
            assert cloud_msg.header.stamp.to_nsec() // 1000 == result["timestamp_us"], "the cloud carries the depth frame's stamp"
            assert cloud_msg.header.frame_id == "camera_depth_optical_frame"
            xyz, rgb = convert.read_cloud_bytes(bytes(cloud_msg.data), cloud_msg.width)
            assert cloud_msg.width == len(want_xyz) > 0
            assert np.abs(xyz - want_xyz).max() <= 1e-6 and np.array_equal(rgb, want_rgb)
            return api

        def same_box(pose, extent, box: dict) -> None:
            """A PoseStamped and Vector3Stamped hold exactly zsg-serve's oriented box."""
            p, q, v = pose.pose.position, pose.pose.orientation, extent.vector
            assert np.allclose([p.x, p.y, p.z], box["centre"], atol=1e-6), (p, box)
            assert np.allclose([q.x, q.y, q.z, q.w], box["rotation"], atol=1e-6), (q, box)
            assert np.allclose([v.x, v.y, v.z], box["extents"], atol=1e-6), (v, box)
            assert pose.header.frame_id == extent.header.frame_id == "camera_depth_optical_frame"

        first, latency = ask(query, 1)
        assert first["boxes"], first
        api = check(first, listener.wait("cloud", 1)[0][1])
        # ~pose and ~extent are the HTTP answer's oriented box on the same frame.
        same_box(listener.wait("pose", 1)[0][1], listener.wait("extent", 1)[0][1], api["boxes"][0]["cloud"]["oriented_box"])
        roi = listener.wait("roi", 1)[0][1]
        assert (roi.x_offset, roi.y_offset, roi.width, roi.height) == convert.roi(from_json(Box, first["boxes"][0]), 640, 480)
        centroid = listener.wait("centroid", 1)[0][1]
        assert np.allclose([centroid.point.x, centroid.point.y, centroid.point.z], first["boxes"][0]["cloud"]["centroid"], atol=1e-6)
        assert listener.wait("annotated", 1)[0][1].encoding == "rgb8"
        # A later caption grounds a later frame.
        time.sleep(0.2)
        second, _ = ask(query, 2)
        assert second["timestamp_us"] > first["timestamp_us"] and second["frame_id"] > first["frame_id"]
        check(second, listener.wait("cloud", 2)[1][1])
        # The action answers the same way.
        client = actionlib.SimpleActionClient("/zsg_bridge/ground", GroundAction)
        assert client.wait_for_server(rospy.Duration(10))
        client.send_goal(GroundGoal(phrase=query, top_k=2))
        assert client.wait_for_result(rospy.Duration(20))
        res = client.get_result()
        answer = json.loads(res.json)
        assert len(res.boxes) == len(res.scores) == len(answer["boxes"]) >= 1
        assert res.cloud.width > 0 and res.centroid.header.stamp == res.cloud.header.stamp
        api = check({**answer, "query": query}, res.cloud)
        same_box(res.pose, res.extent, api["boxes"][0]["cloud"]["oriented_box"])
        # A phrase with no word vector: where the model finds nothing (it may still answer some
        # frame with confidence), the result has no cloud and a centroid no client can mistake for
        # a point (test_messages.py checks that centroid on its own).
        client.send_goal(GroundGoal(phrase="the xyzzy", top_k=1))
        assert client.wait_for_result(rospy.Duration(20))
        res = client.get_result()
        if not res.found:
            assert res.cloud.width == 0, json.loads(res.json)
            assert all(np.isnan(v) for v in (res.centroid.point.x, res.centroid.point.y, res.centroid.point.z)), res.centroid
            assert np.isnan(res.pose.pose.position.x) and np.isnan(res.pose.pose.orientation.w) and np.isnan(res.extent.vector.x), res.pose
        # Latency from caption to published result, frames at 30 Hz.
        latencies = [latency]
        for i in range(49):
            _, dt = ask(query, 4 + i)
            latencies.append(dt)
        p50, p95 = np.percentile(latencies, [50, 95]) * 1000
        print(f"\ncaption -> result at {FPS:.0f} Hz input: p50 {p50:.0f} ms, p95 {p95:.0f} ms over {len(latencies)} captions")
        # zsg-serve restarts: the node reconnects and answers the next caption.
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=20)
        time.sleep(1.0)
        server = start_server(port)
        n = len(listener.got["result"])
        caption.publish(String(query))
        _, msg = listener.wait("result", n + 1, timeout=40)[n]
        after = json.loads(msg.data)
        assert after["query"] == query and after["timestamp_us"] > second["timestamp_us"]
        said = [text for _, text in listener.got["log"]]
        lost = next(i for i, text in enumerate(said) if "lost the stream" in text)
        assert any("connected to zsg-serve" in text for text in said[lost:]), f"the reconnect is in the log: {said}"
        player.stop.set()
    finally:
        if node is not None:
            os.killpg(node.pid, signal.SIGINT)
            node.wait(timeout=20)
        server.terminate()
        server.wait(timeout=20)
