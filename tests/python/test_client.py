"""The Python client (clients/python) against a real server: every input type, several phrases,
clouds as arrays, the stream as an iterator, captures and the model routes, every error answer as
its exception, 429 retried after Retry-After, and its dataclasses checked against the OpenAPI
schema so that a field the server adds fails here until the client has it."""

from __future__ import annotations

import dataclasses
import http.server
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, run

sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
import zsg_client  # noqa: E402
from zsg_client import errors, models  # noqa: E402

FIXTURE = ROOT / "target" / "fixture-bundle"
SPEC = json.loads((ROOT / "openapi" / "openapi.json").read_text())


def start(zsg, *extra: str) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(FIXTURE), *extra], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    return p, f"http://{addr}"


@pytest.fixture(scope="module")
def server(zsg, tmp_path_factory):
    p, url = start(zsg, "--capture-dir", str(tmp_path_factory.mktemp("captures")), "--bundle-roots", str(FIXTURE.parent))
    yield url
    p.terminate()
    p.wait(timeout=10)


@pytest.fixture(scope="module")
def scenes(zsg, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes")
    run(zsg, "synth", "--out", out, "--scenes", "4", "--seed", "7")
    return out


def raw(url: str, image: Path, query: str, **fields: str) -> dict:
    args = ["curl", "-sS", "-F", f"image=@{image}", "-F", f"query={query}", *[a for k, v in fields.items() for a in ("-F", f"{k}={v}")], f"{url}/ground"]
    return json.loads(subprocess.run(args, check=True, capture_output=True).stdout)


def test_every_input_type_gives_the_answer_curl_gets(server, scenes) -> None:
    from PIL import Image

    image = scenes / "rgb" / "000000.png"
    want = models.from_json(models.Answer, raw(server, image, "the red mug", top_k="2"))
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    with zsg_client.Client(server) as c:
        for given, order in [(image, None), (str(image), None), (image.read_bytes(), None), (Image.open(image), None), (bgr[..., ::-1].copy(), "rgb"), (bgr, "bgr")]:
            got = c.ground(given, "the red mug", top_k=2, channel_order=order)
            assert isinstance(got, zsg_client.Answer) and got.boxes == want.boxes and got.found == want.found, (type(given), got)
        with pytest.raises(ValueError, match="channel order"):
            c.ground(bgr, "the red mug")
        # Several phrases of one frame: one answer each, in order.
        many = c.ground(image, ["the red mug", "the blue flashlight"])
        assert [a.query for a in many] == ["the red mug", "the blue flashlight"] and many[0].boxes[0] == want.boxes[0]


def test_depth_as_arrays_and_camera_info_give_the_clouds_files_give(server, tmp_path) -> None:
    # The fixture answers "mug" with the grid cell (320, 240)-(480, 360): a block 10 cm nearer than the wall stands there.
    rgb = np.full((480, 640, 3), 90, np.uint8)
    rgb[240:360, 320:480] = (220, 30, 30)
    depth = np.full((480, 640), 1000, np.uint16)
    depth[240:360, 320:480] = 900
    image, depth_file = tmp_path / "rgb.png", tmp_path / "depth.png"
    cv2.imwrite(str(image), rgb[..., ::-1])
    cv2.imwrite(str(depth_file), depth)
    info = {"width": 1280, "height": 960, "K": [1140.6, 0, 640, 0, 1140.6, 480, 0, 0, 1]}
    with zsg_client.Client(server) as c:
        from_file = c.ground(image, "mug", depth=depth_file)
        from_array = c.ground(rgb, "mug", depth=depth, intrinsics=(570.3, 570.3, 320.0, 240.0), channel_order="rgb")
        from_metres = c.ground(image, "mug", depth=depth.astype(np.float32) / 1000.0)
        scaled = c.ground(image, "mug", depth=depth, camera_info=info)
        cloud = from_file.boxes[0].cloud
        assert cloud is not None and cloud.points > 1000, from_file
        for other in (from_array, from_metres, scaled):
            assert other.boxes[0].cloud is not None and np.allclose(other.boxes[0].cloud.centroid, cloud.centroid, atol=1e-4), other
        xyz, colours = c.cloud_points(image, "mug", depth)
        assert xyz.shape == (cloud.points, 3) and colours.shape == (cloud.points, 3) and colours.dtype == np.uint8
        assert np.allclose(xyz.mean(axis=0), cloud.centroid, atol=1e-3) and (colours == (220, 30, 30)).all()
        answer, both = c.ground_with_cloud(image, "mug", depth)
        assert answer.boxes == from_file.boxes and both is not None and np.array_equal(both[0], xyz)
        # Nothing to cut a cloud for: the answer alone.
        nothing, none = c.ground_with_cloud(image, "xyzzy", depth)
        assert (nothing.found, none) == (False, None)


def test_the_mask_decodes_with_pycocotools_to_the_clouds_pixels_over_http_and_the_stream(server) -> None:
    from pycocotools import mask as coco

    # The fixture answers "mug" with the grid cell (320, 240)-(480, 360): a block 10 cm nearer
    # than the wall stands in part of it, and the wall behind the rest.
    rgb = np.full((480, 640, 3), 90, np.uint8)
    rgb[240:360, 320:480] = (220, 30, 30)
    depth = np.full((480, 640), 1000, np.uint16)
    depth[260:350, 330:420] = 900
    k = (570.3, 570.3, 320.0, 240.0)
    with zsg_client.Client(server) as c:
        with pytest.raises(errors.NeedsDepth):
            c.ground(rgb, "mug", channel_order="rgb", mask=True)
        answer = c.ground(rgb, "mug", depth=depth, intrinsics=k, channel_order="rgb", mask=True)
        box = answer.boxes[0]
        assert box.mask is not None and box.cloud is not None, answer
        mine = box.mask.array()
        theirs = coco.decode({"size": box.mask.size, "counts": box.mask.counts.encode()}).astype(bool)
        assert mine.shape == theirs.shape == (480, 640) and np.array_equal(mine, theirs)
        assert c.ground(rgb, "mug", depth=depth, intrinsics=k, channel_order="rgb").boxes[0].mask is None, "only when asked"
        # The cloud's points, projected back through the intrinsics, are the mask's pixels.
        xyz, _ = c.cloud_points(rgb, "mug", depth, intrinsics=k, channel_order="rgb")
    u = np.rint(xyz[:, 0] * k[0] / xyz[:, 2] + k[2]).astype(int)
    v = np.rint(xyz[:, 1] * k[1] / xyz[:, 2] + k[3]).astype(int)
    projected = np.zeros_like(mine)
    projected[v, u] = True
    assert mine.sum() == box.cloud.points == len(xyz) and np.array_equal(projected, mine)
    assert mine[300, 370] and not mine[245, 470], "the block is the object, the wall beside it is not"
    with zsg_client.Client(server).stream(query="mug", mask=True, channel_order="rgb", intrinsics=dict(zip(("fx", "fy", "cx", "cy"), k))) as s:
        results = [e for e in s.send([(rgb, depth)]) if isinstance(e, zsg_client.Result)]
    assert results and results[-1].answer.boxes[0].mask == box.mask
    print(f"mask: {int(mine.sum())} pixels, equal to the cloud's {box.cloud.points} points and to pycocotools' decoding")


def noise_png(width: int, height: int) -> bytes:
    """A PNG that compression cannot shrink: several megabytes on the wire."""
    pixels = np.random.default_rng(5).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return zsg_client.images.png(pixels)


def test_every_early_refusal_reaches_an_async_client_still_uploading(zsg) -> None:
    import asyncio

    import httpx

    big = noise_png(1000, 900)
    assert len(big) > 2_500_000
    files = {"image": ("f.png", big)}
    p, url = start(zsg, "--api-key", "ground-key", "--admin-key", "admin-key", "--body-limit", "3000000")
    q, tight = start(zsg, "--upload-budget-mib", "1")
    try:
        cases = [
            ("401: no key", url, "/ground", {}, {"files": files, "data": {"query": "the mug"}}, 401),
            ("401: a wrong key", url, "/ground", {"Authorization": "Bearer nope"}, {"files": files, "data": {"query": "the mug"}}, 401),
            ("403: the grounding key on an administration route", url, "/captures", {"Authorization": "Bearer ground-key"}, {"files": files, "data": {"query": "the mug", "boxes": "[]"}}, 403),
            ("413: over the body limit", url, "/ground", {"Authorization": "Bearer ground-key"}, {"files": {"image": ("f.png", big + big[:1_000_000])}, "data": {"query": "the mug"}}, 413),
            ("400: not a form", url, "/ground", {"Authorization": "Bearer ground-key", "Content-Type": "image/png"}, {"content": big}, 400),
        ]

        async def tries(base: str, path: str, headers: dict, body: dict, n: int = 10) -> list[str]:
            got = []
            async with httpx.AsyncClient(timeout=30) as client:
                for _ in range(n):
                    try:
                        r = await client.post(f"{base}{path}", headers=headers, **body)
                        got.append(f"{r.status_code} {r.json()['error_type']}")
                    except httpx.HTTPError as e:
                        got.append(repr(e))
            return got

        for what, base, path, headers, body, status in cases:
            got = asyncio.run(tries(base, path, headers, body))
            assert all(g.startswith(str(status)) for g in got), f"{what}: {got}"
        # The client's own async client raises the error's class, not the transport's.

        async def client_tries() -> list[type]:
            out = []
            async with zsg_client.AsyncClient(url, retries=0) as c:
                for _ in range(10):
                    try:
                        await c.ground(big, "the mug")
                        out.append(type(None))
                    except Exception as e:  # what it raises is the point
                        out.append(type(e))
            return out

        assert set(asyncio.run(client_tries())) == {errors.Unauthorized}
        # 429: while one upload holds the upload budget, another is told to come back.
        addr = tight.removeprefix("http://").split(":")
        with socket.create_connection((addr[0], int(addr[1]))) as holder:
            holder.sendall(b"POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 800000\r\n\r\n--b\r\n")
            time.sleep(0.3)
            small = {"files": {"image": ("f.png", noise_png(400, 400))}, "data": {"query": "the mug"}}
            got = asyncio.run(tries(tight, "/ground", {}, small, n=5))
        assert all(g.startswith("429") for g in got), got
        print("refusals: 401, 403, 413, 400 and 429 each reached httpx's async client mid-upload, 10 of 10 (429: 5 of 5)")
    finally:
        for proc in (p, q):
            proc.terminate()
            proc.wait(timeout=10)


def test_every_error_answer_is_its_own_exception(zsg, server, scenes) -> None:
    image = scenes / "rgb" / "000000.png"
    with zsg_client.Client(server) as c:
        with pytest.raises(errors.EmptyQuery) as e:
            c.ground(image, "   ")
        assert e.value.status == 422 and e.value.error_type == "empty_query" and "say which object" in e.value.message
        with pytest.raises(errors.InvalidImage):
            c.ground(b"not an image", "the mug")
        with pytest.raises(errors.NeedsDepth):
            c.cloud_points(image, "the mug", None)
        with pytest.raises(errors.NoPreviousModel):
            c.rollback()
        with pytest.raises(zsg_client.ZsgError):
            c.delete_capture("cap-999999")
    p, url = start(zsg, "--api-key", "s3cret")
    try:
        with pytest.raises(errors.Unauthorized):
            zsg_client.Client(url).ground(image, "the mug")
        assert zsg_client.Client(url, api_key="s3cret").ground(image, "the mug").boxes
        with pytest.raises(errors.Unauthorized):
            zsg_client.Client(url).stream(query="the mug").__enter__()
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_429_is_retried_after_the_servers_retry_after() -> None:
    asked: list[float] = []

    class Busy(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the standard library's name)
            asked.append(time.monotonic())
            busy = len(asked) < 3
            body = json.dumps({"error": "the queue is full", "error_type": "queue_full"} if busy else {"model": "m"}).encode()
            self.send_response(429 if busy else 200)
            if busy:
                self.send_header("Retry-After", "0.2")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_: object) -> None:
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Busy)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_port}"
        assert zsg_client.Client(url).info() == {"model": "m"}
        assert len(asked) == 3 and asked[2] - asked[1] >= 0.19
        asked.clear()
        with pytest.raises(errors.QueueFull) as e:
            zsg_client.Client(url, retries=1).info()
        assert e.value.retry_after == 0.2 and len(asked) == 2
    finally:
        httpd.shutdown()


def test_the_stream_yields_typed_events_latest_frame_winning(server, scenes) -> None:
    frames = [cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for p in sorted((scenes / "rgb").glob("*.png"))]

    def at_30_fps(n: int):
        start = time.monotonic()
        for i in range(n):
            yield frames[i % len(frames)]
            time.sleep(max(0.0, start + (i + 1) / 30 - time.monotonic()))

    # An array's channel order must be said, on the stream as to ground().
    with zsg_client.Client(server).stream(query="the red mug") as s, pytest.raises(ValueError, match="channel_order"):
        list(s.send(at_30_fps(1)))
    with zsg_client.Client(server).stream(query="the red mug", clouds=True, channel_order="rgb") as s:
        assert s.config["query"] == "the red mug" and s.config["clouds"] is True
        events = list(s.send(at_30_fps(300)))
    results = [e for e in events if isinstance(e, zsg_client.Result)]
    notices = [e for e in events if isinstance(e, zsg_client.Notice)]
    assert [n.reason for n in notices] == ["needs_depth"], notices
    assert not [e for e in events if isinstance(e, zsg_client.StreamError)]
    ids = [r.frame_id for r in results]
    assert ids == sorted(ids) and ids[-1] == 299 and len(results) + sum(r.skipped for r in results) == 300, (len(results), ids[-5:])
    assert all(isinstance(r.answer, zsg_client.Answer) and r.answer.query == "the red mug" for r in results)
    # The same frame over HTTP gives the same boxes.
    with zsg_client.Client(server) as c:
        last = c.ground(frames[299 % len(frames)], "the red mug", channel_order="rgb")
    assert results[-1].answer.boxes == last.boxes


def test_the_stream_reopens_after_a_server_restart_and_says_so(zsg, scenes) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    serve = [str(zsg), "serve", "--host", "127.0.0.1", "--port", str(port), "--model", str(FIXTURE)]
    p = subprocess.Popen(serve, stdout=subprocess.DEVNULL)
    frame = (scenes / "rgb" / "000000.png").read_bytes()
    restarted: list[subprocess.Popen] = []

    def frames():
        for i in range(120):
            if i == 40:
                p.kill()
                p.wait()
                restarted.append(subprocess.Popen(serve, stdout=subprocess.DEVNULL))
            yield frame
            time.sleep(1 / 30)

    try:
        deadline = time.time() + 30
        while True:
            try:
                stream = zsg_client.Client(f"http://127.0.0.1:{port}").stream(query="the red mug").__enter__()
                break
            except OSError:
                assert time.time() < deadline, "the server did not start"
                time.sleep(0.2)
        with stream as s:
            events = list(s.send(frames()))
        kinds = [type(e).__name__ for e in events]
        at = kinds.index("Notice")
        assert events[at].reason == "reconnected" and "Result" in kinds[:at] and "Result" in kinds[at + 1 :], kinds
        assert s.config["query"] == "the red mug", "the settings were sent again"
    finally:
        for q in [p, *restarted]:
            q.kill()
            q.wait()


def test_live_answers_each_phrase_on_the_newest_frame_and_fails_a_bad_one(server, scenes) -> None:
    frames = [cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for p in sorted((scenes / "rgb").glob("*.png"))]
    seen: list[tuple[zsg_client.Result, zsg_client.Pending | None]] = []
    with zsg_client.Client(server).live(lambda r, p: seen.append((r, p)), top_k=2, channel_order="rgb") as live:
        # A burst faster than the server answers: only the newest frame waiting is sent.
        for i in range(60):
            live.send_frame(frames[i % len(frames)], frame_id=100 + i, timestamp_us=5_000_000 + i)
        time.sleep(0.5)
        pending = live.ask("the red mug")
        assert pending.wait(10) and pending.error is None, pending.error
        result = pending.result
        assert result is not None and result.frame_id == 159 and result.timestamp_us == 5_000_059, (result.frame_id, result.timestamp_us)
        assert result.answer.query == "the red mug" and len(result.answer.boxes) <= 2 and result.raw["type"] == "result"
        assert seen[-1] == (result, pending)
        with zsg_client.Client(server) as c:
            assert c.ground(frames[159 % len(frames)], "the red mug", channel_order="rgb", top_k=2).boxes == result.answer.boxes
        # A phrase of its own top_k, then a phrase the server refuses: its error, as its exception.
        one = live.ask("the blue cup", top_k=1)
        bad = live.ask("x" * 5000)
        assert one.wait(10) and one.result is not None and len(one.result.answer.boxes) <= 1
        assert bad.wait(10) and bad.result is None and isinstance(bad.error, errors.QueryTooLong), bad.error
        waiting = live.ask("the red mug")
    assert waiting.wait(1) and (waiting.result is not None or isinstance(waiting.error, errors.ZsgError)), "close finishes what waits"


def test_live_takes_the_readmes_one_argument_callback_and_a_callback_that_raises_loses_nothing(server, scenes) -> None:
    frame = (scenes / "rgb" / "000000.png").read_bytes()
    said: list[tuple[str, str]] = []
    results: list[zsg_client.Result] = []

    def on_result(result):  # the README's form: the result alone
        results.append(result)
        if len(results) == 1:
            raise RuntimeError("a bug in the caller's callback")

    with zsg_client.Client(server).live(on_result, log=lambda level, text: said.append((level, text)), timeout=5) as live:
        live.send_frame(frame)
        for query in ("the red mug", "the blue cup", "the red mug"):
            pending = live.ask(query)
            assert pending.wait(10), f"{query}: the phrase never ended"
            assert pending.error is None and pending.result is not None and pending.result.answer.query == query, pending.error
    assert [r.answer.query for r in results] == ["the red mug", "the blue cup", "the red mug"]
    errors_said = [t for level, t in said if level == "error"]
    assert len(errors_said) == 1 and "RuntimeError: a bug in the caller's callback" in errors_said[0] and "Traceback" in errors_said[0], said
    assert not [t for _, t in said if "lost the stream" in t], said


def test_live_fails_a_phrase_the_server_never_answers_and_bounds_those_waiting() -> None:
    from websockets.sync.server import serve

    def mute(ws) -> None:
        ws.send(json.dumps({"type": "hello", "model": "mute"}))
        for _ in ws:
            pass

    with serve(mute, "127.0.0.1", 0) as srv:
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        port = srv.socket.getsockname()[1]
        with zsg_client.Client(f"http://127.0.0.1:{port}").live(lambda r, p: None, timeout=0.5) as live:
            live.send_frame(b"\xff\xd8 a frame")
            pending = live.ask("the mug")
            assert pending.wait(5) and isinstance(pending.error, errors.Timeout) and "within 0.5 s" in pending.error.message
            assert live.model == "mute"
            # Phrases waiting behind an unanswered one are bounded: the oldest give way.
            live.max_waiting = 3
            asked = [live.ask("the mug 0")]
            time.sleep(0.2)  # sent, and unanswered
            asked += [live.ask(f"the mug {i}") for i in range(1, 6)]
            dropped = [p for p in asked if p.wait(0.1) and isinstance(p.error, errors.QueueFull)]
            assert len(dropped) == 2 and dropped[0].query == "the mug 1", [p.query for p in dropped]
        srv.shutdown()


def test_captures_and_the_model_routes(server, scenes) -> None:
    image = scenes / "rgb" / "000001.png"
    with zsg_client.Client(server) as c:
        sample = c.capture(image, "the white box", [[10, 10, 60, 50]])
        assert isinstance(sample, zsg_client.CapturedSample) and sample.boxes == [[10.0, 10.0, 60.0, 50.0]]
        listed = c.captures()
        assert [s.id for s in listed.samples] == [sample.id] and listed.count == 1
        c.delete_capture(sample.id)
        assert c.captures().count == 0
        before = c.info()["model"]
        info = c.reload()
        assert isinstance(info, zsg_client.ModelInfo) and info.model == before
        assert c.rollback().model == before


def drift(spec: dict) -> list[str]:
    """Where the client's dataclasses and error types differ from the server's OpenAPI schema."""
    schemas = spec["components"]["schemas"]
    bad = []
    for cls, name in models.SCHEMAS.items():
        server = set(schemas[name].get("properties", {}))
        client = {f.name for f in dataclasses.fields(cls)}
        if server != client:
            bad.append(f"{cls.__name__} vs {name}: only the server has {sorted(server - client)}, only the client {sorted(client - server)}")
    if sorted(schemas["ErrorType"]["enum"]) != sorted(errors.ERROR_TYPES):
        bad.append(f"error types: {sorted(set(schemas['ErrorType']['enum']) ^ set(errors.ERROR_TYPES))}")
    return bad


def test_the_dataclasses_mirror_the_openapi_schema_and_a_new_field_fails() -> None:
    assert drift(SPEC) == []
    grown = json.loads(json.dumps(SPEC))
    grown["components"]["schemas"]["GroundResponse"]["properties"]["new_field"] = {"type": "string"}
    grown["components"]["schemas"]["ErrorType"]["enum"].append("new_error")
    assert [b.split(":")[0] for b in drift(grown)] == ["Answer vs GroundResponse", "error types"]


def test_the_readmes_python_examples_run_as_written(server, scenes) -> None:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## From Python") : text.index("## From ROS")]
    blocks = section.split("```python\n")[1:3]
    code = "\n".join(b.split("```")[0] for b in blocks)
    # The scenes the README made with `zsg synth --out /tmp/scenes --scenes 4 --seed 7`, and the test's server.
    code = code.replace("/tmp/scenes", str(scenes)).replace("http://127.0.0.1:8080", server)
    space: dict = {}
    exec(compile(code, "README.md (From Python)", "exec"), space)
    assert space["a"].found and space["a"].route == "zsg_network"
    assert space["cloud"] is not None and space["xyz"].shape[1] == 3


def test_each_error_type_has_its_own_exception_class_under_zsg_error() -> None:
    classes = {t: type(errors.error(400, t, "m")) for t in errors.ERROR_TYPES}
    assert len(set(classes.values())) == len(errors.ERROR_TYPES)
    for t, cls in classes.items():
        assert issubclass(cls, zsg_client.ZsgError) and cls.error_type == t and cls is getattr(errors, cls.__name__)
    assert errors.QueueFull is classes["queue_full"] and type(errors.error(500, "something_new", "m")) is zsg_client.ZsgError
