"""The ROS 2 node against an independent Cyclone DDS peer (this test process, its own participant)
and a real `zsg serve` on the default model. The peer publishes a camera's image, depth (32FC1
metres, the largest frame sets) and camera info at 30 Hz and captions, with ROS 2's topic names
and CDR types made from the `.msg` definitions; it receives Detection2DArray, PointCloud2,
PoseStamped, Vector3Stamped and Bool equal to POST /ground's answer on the same frame; records
them to MCAP and reads them back with ROS 2's schemas (`mcap-ros2-support`, a decoder of its
own); calls the service; sees a QoS mismatch named in the node's log; plays 60 s at 30 fps with
zsg-serve restarted under the node, sampling its memory, each caption grounding the newest
frame; and a camera without depth is said and grounded on its colour images alone."""

from __future__ import annotations

import io
import json
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from cyclonedds.core import Listener
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from zsg_client import ply, ros
from zsg_ros2 import idl, names, pairing

ROOT = Path(__file__).resolve().parents[2]
ZSG = os.environ.get("ZSG_BIN", str(ROOT / "target" / "release" / "zsg"))
FPS = 30.0

sys.path.insert(0, str(ROOT / "tools"))
import zsg_process  # noqa: E402
from zsg_process import free_port  # noqa: E402

SOAK_S = 60.0
# What the node publishes under its name, and the types.
OUTPUTS = {
    "detections": "vision_msgs/Detection2DArray",
    "found": "std_msgs/Bool",
    "cloud": "sensor_msgs/PointCloud2",
    "pose": "geometry_msgs/PoseStamped",
    "extent": "geometry_msgs/Vector3Stamped",
}


# ---------------------------------------------------------------------- without DDS


def test_names_resolve_and_remap_as_rcl_does() -> None:
    args = names.parse(
        [
            "x",
            "--ros-args",
            "-r",
            "__node:=grounder",
            "-r",
            "__ns:=/robot",
            "-r",
            "image:=/camera/color/image_raw",
            "-r",
            "~/found:=/found",
            "-p",
            "top_k:=3",
            "-p",
            "clouds:=false",
            "-p",
            "server:=http://h:1",
        ],
        "zsg",
    )
    assert (args.node, args.namespace) == ("grounder", "/robot")
    assert args.params == {"top_k": 3, "clouds": False, "server": "http://h:1"}
    assert names.remapped("image", args) == "/camera/color/image_raw"
    assert names.remapped("depth", args) == "/robot/depth"
    assert names.remapped("~/detections", args) == "/robot/grounder/detections"
    assert names.remapped("~/found", args) == "/found"
    assert names.topic("/robot/grounder/detections") == "rt/robot/grounder/detections"
    assert names.service_topics("/robot/grounder/ground") == ("rq/robot/grounder/groundRequest", "rr/robot/grounder/groundReply")
    with pytest.raises(names.ArgumentError, match="NAME:=VALUE"):
        names.parse(["--ros-args", "-p", "top_k"], "zsg")


def test_pairing_takes_the_newest_image_with_depth_and_info_within_the_slop() -> None:
    p = pairing.Pairing(slop=0.01)
    assert p.add("image", 1_000_000_000, "i1") is None
    assert p.add("depth", 1_050_000_000, "d-far") is None, "50 ms apart is beyond a 10 ms slop"
    assert p.add("camera_info", 1_000_000_000, "c1") is None
    assert p.add("image", 1_050_000_000, "i2") is None
    assert p.add("camera_info", 1_051_000_000, "c2") == ("i2", "d-far", "c2")
    assert p.add("depth", 1_040_000_000, "old") is None, "nothing older than the last set is kept"


def test_uint8_sequences_are_the_cdr_of_element_by_element_encoding() -> None:
    img = idl.new(idl.message("sensor_msgs/Image"), height=1, width=2, encoding="rgb8", step=6, data=bytes([1, 2, 3, 250, 251, 252]))
    data = img.serialize()
    assert data[:4] == b"\x00\x01\x00\x00", "classic CDR, little-endian, as ROS 2 sends it"
    assert data.endswith(b"\x06\x00\x00\x00\x01\x02\x03\xfa\xfb\xfc"), data
    from mcap_ros2._dynamic import generate_dynamic  # an independent CDR reader over the .msg text

    decoded = generate_dynamic("sensor_msgs/Image", idl.definition("sensor_msgs/Image"))["sensor_msgs/Image"](data)
    assert bytes(decoded.data) == bytes([1, 2, 3, 250, 251, 252]) and decoded.encoding == "rgb8"


def test_compressed_images_and_depth_in_metres_reach_the_server_as_the_protocol_says(tmp_path) -> None:
    """The node's inputs besides the DDS test's raw bgr8 with 32FC1 depth: a CompressedImage goes
    as it is (JPEG), 32FC1 metres as 16-bit PNG millimetres, the camera info as intrinsics."""
    from websockets.sync.server import serve
    from zsg_ros2.node import Node

    got: list[object] = []

    def server(ws) -> None:
        ws.send(json.dumps({"type": "hello", "model": "recorder"}))
        for message in ws:
            got.append(message)

    with serve(server, "127.0.0.1", 0) as srv:
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        port = srv.socket.getsockname()[1]
        args = names.parse(["--ros-args", "-p", f"server:=ws://127.0.0.1:{port}/ws", "-p", "compressed:=true"], "zsg_input_test")
        node = Node(args, log_stream=io.StringIO())
        try:
            m = idl.message
            header = m("std_msgs/Header")(stamp=m("builtin_interfaces/Time")(sec=12, nanosec=345_678_000), frame_id="cam")
            jpeg = b"\xff\xd8\xff\xe0 a JPEG"
            metres = np.array([[0.5, np.nan], [1.25, -1.0]], np.float32)
            node.on_frame(
                idl.new(m("sensor_msgs/CompressedImage"), header=header, format="rgb8; jpeg compressed bgr8", data=jpeg),
                idl.new(m("sensor_msgs/Image"), header=header, height=2, width=2, encoding="32FC1", step=8, data=metres.tobytes()),
                idl.new(m("sensor_msgs/CameraInfo"), header=header, k=[500.0, 0.0, 1.0, 0.0, 501.0, 0.5, 0.0, 0.0, 1.0]),
            )
            deadline = time.time() + 10
            while not any(isinstance(x, bytes) for x in got) and time.time() < deadline:
                time.sleep(0.05)
        finally:
            node.close()
        srv.shutdown()
    frame = next(x for x in got if isinstance(x, bytes))
    _, _, rgb_code, depth_code, _, _, stamp_us, _, _, n_rgb, n_depth = struct.unpack("<4sBBBBQQHHII", frame[:36])
    assert (rgb_code, depth_code, stamp_us) == (0, 1, 12_345_678) and frame[36 : 36 + n_rgb] == jpeg
    from PIL import Image

    depth = np.asarray(Image.open(io.BytesIO(frame[36 + n_rgb : 36 + n_rgb + n_depth])))
    assert depth.tolist() == [[500, 0], [1250, 0]], "metres to millimetres, NaN and negatives invalid"
    configs = [json.loads(x) for x in got if isinstance(x, str)]
    assert {"fx": 500.0, "fy": 501.0, "cx": 1.0, "cy": 0.5} in [c.get("intrinsics") for c in configs]


# ---------------------------------------------------------------------- the node over DDS


def test_help_prints_the_parameters_without_starting_the_node() -> None:
    done = subprocess.run([sys.executable, "-m", "zsg_ros2", "--help"], capture_output=True, text=True, timeout=20)
    assert done.returncode == 0, done.stderr
    for name in ("server", "use_depth", "receive_buffer_mib", "timeout"):
        assert f"  {name} " in done.stdout, done.stdout
    assert "connected" not in done.stderr and "streaming to" not in done.stderr, done.stderr


def test_the_service_definition_ships_inside_the_node_package_as_the_interface_package_has_it() -> None:
    shipped = ROOT / "ros2" / "zsg_ros2" / "src" / "zsg_ros2" / "interfaces" / "zsg_interfaces" / "srv" / "Ground.srv"
    assert not shipped.is_symlink(), "a symlink out of the package breaks a wheel built elsewhere"
    assert shipped.read_text() == (ROOT / "ros2" / "zsg_interfaces" / "srv" / "Ground.srv").read_text()
    links = [p for p in (ROOT / "ros2" / "zsg_ros2" / "src").rglob("*") if p.is_symlink()]
    assert not links, links


def start_server(port: int) -> subprocess.Popen:
    return zsg_process.start_server(ZSG, port, ROOT / "models" / "zsg-lite-synth")


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def qos(reliable: bool, depth: int = 10) -> Qos:
    r = Policy.Reliability.Reliable(duration(milliseconds=100)) if reliable else Policy.Reliability.BestEffort
    return Qos(r, Policy.History.KeepLast(depth), Policy.DataRepresentation(use_cdrv0_representation=True))


class Peer:
    """The other side: a camera, a caption publisher, a service client and a listener of everything
    the node publishes (each sample kept with its arrival time and its CDR bytes)."""

    def __init__(self, domain: int, scenes: list[dict], depth: bool = True) -> None:
        self.dp = DomainParticipant(domain)
        self.scenes, self.scene, self.with_depth = scenes, 0, depth
        self.cv = threading.Condition()
        self.got: dict[str, list[tuple[float, object, bytes]]] = {k: [] for k in ("detections", "found", "cloud", "pose", "extent", "reply")}
        self.shown: list[tuple[int, int, float]] = []  # (stamp ns, scene, sent at)
        self.topics: dict[str, Topic] = {}
        m = idl.message
        self.image = DataWriter(self.dp, self.topic("/camera/color/image_raw", m("sensor_msgs/Image")), qos=qos(False, 5))
        self.depth = DataWriter(self.dp, self.topic("/camera/depth/image_raw", m("sensor_msgs/Image")), qos=qos(False, 5))
        self.info = DataWriter(self.dp, self.topic("/camera/depth/camera_info", m("sensor_msgs/CameraInfo")), qos=qos(False, 5))
        self.caption = DataWriter(self.dp, self.topic("/zsg/caption", m("std_msgs/String")), qos=qos(True))

        self.readers = [DataReader(self.dp, self.topic(f"/zsg/{k}", m(t)), qos=qos(True), listener=self.listener(k)) for k, t in OUTPUTS.items()]
        request, reply = idl.service("zsg_interfaces/srv/Ground")
        rq, rr = names.service_topics("/zsg/ground")
        self.request_type = request
        self.requests = DataWriter(self.dp, Topic(self.dp, rq, request), qos=qos(True))
        self.readers.append(DataReader(self.dp, Topic(self.dp, rr, reply), qos=qos(True), listener=self.listener("reply")))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.play, daemon=True)

    def topic(self, fqn: str, cls: type) -> Topic:
        if fqn not in self.topics:
            self.topics[fqn] = Topic(self.dp, names.topic(fqn), cls)
        return self.topics[fqn]

    def listener(self, kind: str) -> Listener:
        peer = self

        class L(Listener):
            def on_data_available(self, reader) -> None:
                for s in reader.take(N=32):
                    with peer.cv:
                        peer.got[kind].append((time.monotonic(), s, s.serialize()))
                        peer.cv.notify_all()

        return L()

    def wait(self, kind: str, count: int, timeout: float = 30.0) -> list:
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.got[kind]) >= count, timeout), f"{kind}: {len(self.got[kind])} of {count} after {timeout} s"
            return list(self.got[kind])

    def play(self) -> None:
        m = idl.message
        Header, Time = m("std_msgs/Header"), m("builtin_interfaces/Time")
        n, start = 0, time.monotonic()
        while not self.stop.is_set():
            i = self.scene
            s = self.scenes[i]
            ns = time.time_ns()
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            h, w = s["rgb"].shape[:2]
            self.shown.append((ns, i, time.monotonic()))
            k = s["k"]
            info = idl.new(
                m("sensor_msgs/CameraInfo"), header=Header(stamp=stamp, frame_id="camera_depth_optical_frame"), height=h, width=w, k=[k["fx"], 0.0, k["cx"], 0.0, k["fy"], k["cy"], 0.0, 0.0, 1.0]
            )
            self.image.write(
                idl.new(m("sensor_msgs/Image"), header=Header(stamp=stamp, frame_id="camera_color_optical_frame"), height=h, width=w, encoding="bgr8", step=w * 3, data=s["rgb"][:, :, ::-1].tobytes())
            )
            if self.with_depth:
                # Metres as 32FC1 (a RealSense's aligned depth in ROS 2): the largest frame sets.
                metres = (s["depth"].astype(np.float32) / 1000.0).astype("<f4")
                self.depth.write(
                    idl.new(m("sensor_msgs/Image"), header=Header(stamp=stamp, frame_id="camera_depth_optical_frame"), height=h, width=w, encoding="32FC1", step=w * 4, data=metres.tobytes())
                )
                self.info.write(info)
            n += 1
            time.sleep(max(0.0, start + n / FPS - time.monotonic()))

    def say(self, text: str) -> None:
        self.caption.write(idl.message("std_msgs/String")(data=text))

    def newest_shown(self, before: float) -> int:
        return max(ns for ns, _, at in self.shown if at <= before)


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> tuple[list[dict], list[dict]]:
    data = tmp_path_factory.mktemp("scenes")
    subprocess.run([ZSG, "synth", "--out", str(data), "--scenes", "4", "--seed", "31"], check=True, capture_output=True)
    samples = [json.loads(line) for line in (data / "samples.jsonl").read_text().splitlines()]
    out, seen = [], set()
    for s in samples:
        if s["image"] not in seen:
            seen.add(s["image"])
            out.append({"rgb": read_png(data / s["image"]), "depth": read_png(data / s["depth"]), "k": s["intrinsics"], "rgb_path": data / s["image"], "depth_path": data / s["depth"]})
    return out, samples


def post_ground(base: str, scene: dict, query: str, fmt: str = "json", top_k: int = 1) -> httpx.Response:
    files = {"image": scene["rgb_path"].read_bytes(), "depth": scene["depth_path"].read_bytes()}
    data = {"query": query, "top_k": str(top_k), **{k: str(v) for k, v in scene["k"].items()}}
    r = httpx.post(f"{base}/ground", params={"format": fmt}, files=files, data=data, timeout=30)
    r.raise_for_status()
    return r


def found_phrase(base: str, scenes: tuple[list[dict], list[dict]], also) -> tuple[str, int]:
    """A phrase of the scenes that POST /ground finds in one of them (and whose answer meets
    `also`), and that scene's index: asked of the API first, whatever the model."""
    all_scenes, samples = scenes
    for s in samples:
        for i, sc in enumerate(all_scenes):
            a = post_ground(base, sc, s["query"]).json()
            if a["found"] and also(a):
                return s["query"], i
    raise AssertionError("no phrase is found in these scenes")


def start_node(domain: int, base: str, log_path: Path) -> subprocess.Popen:
    """The node on `domain`, its camera remapped to the peer's topics, logging to `log_path`."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    remaps = ["-r", "__node:=zsg", "-r", "image:=/camera/color/image_raw", "-r", "depth:=/camera/depth/image_raw", "-r", "camera_info:=/camera/depth/camera_info", "-r", "~/caption:=/zsg/caption"]
    with open(log_path, "w") as log:
        return subprocess.Popen([sys.executable, "-m", "zsg_ros2", "--ros-args", *remaps, "-p", f"server:={base}"], env=env, stderr=log, start_new_session=True)


def same_answer(det, cloud, pose, extent, found, api: dict, xyz: np.ndarray, query: str) -> None:
    """The node's messages hold exactly the HTTP answer on the same frame."""
    assert found.data is True and len(det.detections) == len(api["boxes"]) >= 1
    for d, b in zip(det.detections, api["boxes"]):
        c, sx, sy = d.bbox.center.position, d.bbox.size_x, d.bbox.size_y
        assert np.allclose([c.x - sx / 2, c.y - sy / 2, c.x + sx / 2, c.y + sy / 2], [b["x1"], b["y1"], b["x2"], b["y2"]], atol=1e-6), (d.bbox, b)
        assert d.results[0].hypothesis.class_id == query and abs(d.results[0].hypothesis.score - b["confidence"]) < 1e-9
    assert det.header.frame_id == "camera_color_optical_frame"
    got_xyz, _ = ros.read_cloud_bytes(bytes(cloud.data), cloud.width)
    assert cloud.width == len(xyz) > 0 and np.abs(got_xyz - xyz).max() <= 1e-6
    assert cloud.header.frame_id == pose.header.frame_id == "camera_depth_optical_frame"
    box = api["boxes"][0]["cloud"]["oriented_box"]
    p, q, v = pose.pose.position, pose.pose.orientation, extent.vector
    assert np.allclose([p.x, p.y, p.z], box["centre"], atol=1e-6) and np.allclose([q.x, q.y, q.z, q.w], box["rotation"], atol=1e-6)
    assert np.allclose([v.x, v.y, v.z], box["extents"], atol=1e-6)
    centroid = api["boxes"][0]["cloud"]["centroid"]
    assert np.allclose(xyz.mean(axis=0), centroid, atol=1e-4), "the cloud is the answer's object"


def test_the_node_interoperates_with_a_cyclone_peer_answers_as_post_ground_records_to_mcap_and_survives_a_restart(scenes, tmp_path) -> None:
    all_scenes, _ = scenes
    domain = random.randint(20, 200)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(port)
    # A phrase whose answer has a cloud in a scene (asked of the API first, whatever the model).
    query, scene_index = found_phrase(base, scenes, lambda a: bool(a["boxes"] and a["boxes"][0].get("cloud", {}).get("oriented_box")))
    log_path = tmp_path / "node.log"
    node = start_node(domain, base, log_path)
    peer = Peer(domain, all_scenes)
    peer.scene = scene_index
    try:
        peer.thread.start()
        time.sleep(2.0)  # discovery, and the node's stream open with frames flowing

        def ask(text: str) -> dict[str, object]:
            """A caption and the messages that answer it (the next of each kind)."""
            counts = {k: len(v) for k, v in peer.got.items()}
            peer.say(text)
            found = peer.wait("found", counts["found"] + 1)[counts["found"]][1]
            out: dict[str, object] = {"found": found}
            for kind in ("detections", "cloud") + (("pose", "extent") if found.data else ()):
                out[kind] = peer.wait(kind, counts[kind] + 1)[counts[kind]][1]
            return out

        got = ask(query)
        scene = all_scenes[scene_index]
        api = post_ground(base, scene, query).json()
        xyz, _ = ply.read(post_ground(base, scene, query, "ply").content)
        same_answer(got["detections"], got["cloud"], got["pose"], got["extent"], got["found"], api, xyz, query)
        stamp = got["detections"].header.stamp
        assert any(ns == stamp.sec * 1_000_000_000 + stamp.nanosec for ns, _, _ in peer.shown), "the image's own stamp"
        # Nothing found: found false, an empty array, an empty cloud — never the last box.
        nothing = ask("the xyzzy")
        assert nothing["found"].data is False and nothing["detections"].detections == [] and nothing["cloud"].width == 0

        # The service answers the same.
        peer.requests.write(idl.new(peer.request_type, client_guid=77, sequence_number=1, phrase=query, top_k=0))
        reply = peer.wait("reply", 1)[0][1]
        assert (reply.client_guid, reply.sequence_number) == (77, 1)
        same_answer(reply.detections, reply.cloud, reply.pose, reply.extent, idl.message("std_msgs/Bool")(data=reply.found), api, xyz, query)
        assert json.loads(reply.json)["query"] == query

        # Recorded traffic: MCAP with ROS 2 schemas, read back by mcap-ros2-support's own decoder.
        from mcap.reader import make_reader
        from mcap.writer import Writer
        from mcap_ros2.decoder import DecoderFactory

        mcap_path = tmp_path / "zsg.mcap"
        with open(mcap_path, "wb") as f:
            w = Writer(f)
            w.start("ros2", "zsg-serve test")
            for kind, type_name in OUTPUTS.items():
                sid = w.register_schema(type_name.replace("/", "/msg/"), "ros2msg", idl.definition(type_name).encode())
                cid = w.register_channel(f"/zsg/{kind}", "cdr", sid)
                for at, _, data in peer.got[kind]:
                    w.add_message(cid, log_time=int(at * 1e9), publish_time=int(at * 1e9), data=data)
            w.finish()
        with open(mcap_path, "rb") as f:
            decoded = {}
            for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                decoded.setdefault(channel.topic, []).append((schema.name, msg))
        assert {t: len(v) for t, v in decoded.items()} == {f"/zsg/{k}": len(peer.got[k]) for k in OUTPUTS}
        schema, det = decoded["/zsg/detections"][0]
        want = peer.got["detections"][0][1]
        assert schema == "vision_msgs/msg/Detection2DArray" and det.detections[0].results[0].hypothesis.class_id == query
        assert det.detections[0].bbox.size_x == want.detections[0].bbox.size_x and det.header.frame_id == want.header.frame_id
        _, cloud = decoded["/zsg/cloud"][0]
        assert cloud.width == peer.got["cloud"][0][1].width and bytes(cloud.data) == bytes(peer.got["cloud"][0][1].data)

        # A peer whose QoS does not match: a best-effort caption publisher, the node's subscription
        # reliable. The node says so.
        mismatched = DataWriter(peer.dp, peer.topics["/zsg/caption"], qos=qos(False))
        deadline = time.time() + 10
        while "QoS mismatch on /zsg/caption" not in log_path.read_text() and time.time() < deadline:
            time.sleep(0.2)
        said = log_path.read_text()
        assert "QoS mismatch on /zsg/caption" in said and "reliability" in said, said[-2000:]
        del mismatched

        # 60 s of frames at 30 Hz; zsg-serve is stopped at 20 s and started again. A caption every
        # 0.5 s while it is up, each answer awaited: the frame it grounded is the newest the peer had
        # shown when it asked, give or take the way through DDS and the pairing.
        rss: list[float] = []
        lags_ms: list[float] = []
        unanswered = 0
        down = threading.Event()
        holder = {"server": server, "restarted_at": None}

        def restart() -> None:
            down.set()
            holder["server"].send_signal(signal.SIGTERM)
            holder["server"].wait(timeout=30)
            time.sleep(2.0)
            holder["server"] = start_server(port)
            holder["restarted_at"] = time.monotonic()
            time.sleep(1.0)
            down.clear()

        restarter = threading.Thread(target=restart, daemon=True)
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < SOAK_S:
            if len(rss) < (now - t0) / 2:
                rss.append(rss_mib(node.pid))
            if now - t0 > 20 and not restarter.is_alive() and holder["restarted_at"] is None:
                restarter.start()
                time.sleep(0.2)
            if down.is_set():
                time.sleep(0.1)
                continue
            count = len(peer.got["found"])
            newest = peer.newest_shown(time.monotonic())
            peer.say(query)
            try:
                peer.wait("found", count + 1, timeout=5.0)
                det = peer.wait("detections", count + 1, timeout=1.0)[count][1]
            except AssertionError:
                unanswered += 1
                continue
            lags_ms.append((newest - (det.header.stamp.sec * 1_000_000_000 + det.header.stamp.nanosec)) / 1e6)
            time.sleep(max(0.0, now + 0.5 - time.monotonic()))
        restarter.join(timeout=60)
        server = holder["server"]
        restart_at = holder["restarted_at"]
        assert restart_at is not None, "zsg-serve was restarted"
        after = [at for at, _, _ in peer.got["found"] if at > restart_at]
        p50, p95 = np.percentile(lags_ms, [50, 95])
        print(
            f"\nsoak: {len(lags_ms)} captions answered ({len(after)} after the restart), {unanswered} not; grounded frame older than the newest shown at the caption: p50 {p50:.0f} ms, p95 {p95:.0f} ms, max {max(lags_ms):.0f} ms; node RSS {min(rss):.1f}–{max(rss):.1f} MiB over {len(rss)} samples"
        )
        assert unanswered <= 1 and len(after) >= 10, (unanswered, len(after))
        assert max(lags_ms) < 400, f"a caption grounded an old frame: {sorted(lags_ms)[-5:]}"
        warm = rss[len(rss) // 4 :]
        assert max(warm) - min(warm) < 40, f"the node's memory grows: {rss}"
        said = log_path.read_text()
        if int(Path("/proc/sys/net/core/rmem_max").read_text()) >= 4 << 20:
            assert "net.core.rmem_max" not in said, "the buffer the node asks for is within the OS's cap"
        lost = said.index("lost the stream")
        assert "connected to zsg-serve" in said[lost:], said[-3000:]
    finally:
        peer.stop.set()
        os.killpg(node.pid, signal.SIGINT)
        node.wait(timeout=20)
        server.terminate()
        server.wait(timeout=20)


def test_a_camera_without_depth_is_said_and_grounded_on_its_own_newest_images(scenes, tmp_path) -> None:
    all_scenes, _ = scenes
    domain = random.randint(201, 230)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(port)
    query, scene_index = found_phrase(base, scenes, lambda a: True)
    log_path = tmp_path / "node.log"
    node = start_node(domain, base, log_path)
    peer = Peer(domain, all_scenes, depth=False)
    peer.scene = scene_index
    try:
        peer.thread.start()
        deadline = time.time() + 20
        while "use_depth:=false" not in log_path.read_text() and time.time() < deadline:
            time.sleep(0.2)
        said = log_path.read_text()
        assert "use_depth:=false" in said and "/camera/depth/image_raw" in said, said[-2000:]
        lags_ms = []
        for _ in range(5):
            count = len(peer.got["found"])
            newest = peer.newest_shown(time.monotonic())
            peer.say(query)
            found = peer.wait("found", count + 1, timeout=10.0)[count][1]
            det = peer.wait("detections", count + 1, timeout=2.0)[count][1]
            stamp = det.header.stamp.sec * 1_000_000_000 + det.header.stamp.nanosec
            assert found.data is True and det.detections, "the colour image alone answers"
            assert any(ns == stamp for ns, _, _ in peer.shown), "a frame the peer showed"
            lags_ms.append((newest - stamp) / 1e6)
            time.sleep(0.3)
        print(f"\nno depth: 5 captions answered on the colour images; grounded frame older than the newest shown: max {max(lags_ms):.0f} ms")
        assert max(lags_ms) < 400, lags_ms
        assert not peer.got["cloud"], "no cloud without depth"
    finally:
        peer.stop.set()
        os.killpg(node.pid, signal.SIGINT)
        node.wait(timeout=20)
        server.terminate()
        server.wait(timeout=20)
