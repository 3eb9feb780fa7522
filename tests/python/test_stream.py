"""The WebSocket stream end to end against a real server: 300 frames at 30 fps in continuous
mode with the example client, results for the latest frames with the boxes POST /ground gives on
the same frame; and misbehaving clients that must not disturb anyone else."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
import websockets
from conftest import ROOT, run

FIXTURE = ROOT / "target" / "fixture-bundle"
sys.path.insert(0, str(ROOT / "examples"))
import stream_client  # noqa: E402
from zsg_client.stream import frame_message  # noqa: E402


def start(zsg, *extra: str):
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(FIXTURE), *extra], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    return p, addr


@pytest.fixture(scope="module")
def data(zsg, tmp_path_factory):
    out = tmp_path_factory.mktemp("stream")
    run(zsg, "synth", "--out", out, "--scenes", "10", "--seed", "31")
    return out


@pytest.fixture(scope="module")
def server(zsg):
    p, addr = start(zsg, "--ws-max-message", "3000000")
    yield addr
    p.terminate()
    p.wait(timeout=10)


def ground_http(addr: str, image, query: str) -> dict:
    out = subprocess.run(["curl", "-sS", "-F", f"image=@{image}", "-F", f"query={query}", f"http://{addr}/ground"], check=True, capture_output=True).stdout
    return json.loads(out)


def test_300_frames_at_30fps_latest_frame_wins_and_boxes_match_http(server, data, tmp_path) -> None:
    out = tmp_path / "stream.json"
    args = ["--url", f"ws://{server}/ws", "--data", str(data), "--query", "the red mug", "--fps", "30", "--frames", "300", "--json-out", str(out)]
    subprocess.run([sys.executable, str(ROOT / "examples" / "stream_client.py"), *args], check=True, timeout=120)
    got = json.loads(out.read_text())
    s, results = got["summary"], got["results"]
    assert not s["errors"], s["errors"]
    assert s["results"] >= 30, s
    ids = [r["frame_id"] for r in results]
    assert ids == sorted(ids) and len(set(ids)) == len(ids), "results out of order or repeated"
    assert ids[-1] >= 290, f"the last result is for frame {ids[-1]}, not one of the latest"
    assert sum(r["skipped"] for r in results) + len(results) <= 300
    frames = sorted((data / "rgb").glob("*.png"))
    for r in results[-5:]:
        want = ground_http(server, frames[r["frame_id"] % len(frames)], "the red mug")
        assert [b for b in r["boxes"]] == want["boxes"], f"frame {r['frame_id']}"
        assert r["tokens"] == want["tokens"]


async def _misbehave(addr: str) -> None:
    url = f"ws://{addr}/ws"
    good = await websockets.connect(url, max_size=None)
    bad = await websockets.connect(url, max_size=None)
    mute = await websockets.connect(url, max_size=None)
    for ws in (good, bad, mute):
        assert json.loads(await ws.recv())["type"] == "hello"
    frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
    await good.send(json.dumps({"type": "config", "query": "mug"}))
    assert json.loads(await good.recv())["type"] == "config"
    # The bad client: each mistake gets an error message and the connection stays open.
    mistakes = [
        b"XXXX" + bytes(40),  # bad magic
        stream_client.frame_message(1, frame, 1, b"", 0)[:-10],  # lengths disagree
        stream_client.frame_message(2, frame, 7, b"", 0),  # unknown RGB encoding
        stream_client.frame_message(3, frame, 1, b"ab", 9),  # unknown depth encoding
        stream_client.frame_message(4, b"\x01\x02\x03", 2, b"", 0, 2, 2),  # raw RGB of the wrong size
        bytes(10),  # shorter than a header
    ]
    for m in mistakes:
        await bad.send(m)
        e = json.loads(await asyncio.wait_for(bad.recv(), 5))
        assert e["type"] == "error" and e["error_type"] == "invalid_frame", e
    await bad.send("not json")
    assert json.loads(await asyncio.wait_for(bad.recv(), 5))["error_type"] == "invalid_message"
    await bad.send(json.dumps({"type": "config", "top_k": 0}))
    assert json.loads(await asyncio.wait_for(bad.recv(), 5))["error_type"] == "invalid_field"
    # The fixture has no calibration: a confidence threshold is refused when set, not per frame.
    await bad.send(json.dumps({"type": "config", "min_confidence": 0.5}))
    e = json.loads(await asyncio.wait_for(bad.recv(), 5))
    assert e["error_type"] == "invalid_field" and "no calibrated confidence" in e["error"], e
    # A decodable header with an undecodable image: an error naming the frame.
    await bad.send(json.dumps({"type": "config", "query": "mug"}))
    await bad.recv()
    await bad.send(stream_client.frame_message(5, b"not a png", 1, b"", 0))
    e = json.loads(await asyncio.wait_for(bad.recv(), 5))
    assert e["type"] == "error" and e["frame_id"] == 5 and e["error_type"] == "invalid_image", e
    # The mute client floods frames and never reads; the good stream keeps getting results.
    await mute.send(json.dumps({"type": "config", "query": "mug"}))
    for i in range(200):
        await mute.send(stream_client.frame_message(i, frame, 1, b"", 0))
        if i % 20 == 0:
            await good.send(stream_client.frame_message(i, frame, 1, b"", 0))
            r = json.loads(await asyncio.wait_for(good.recv(), 10))
            assert r["type"] == "result" and r["frame_id"] == i, r
    # Oversized: close code 1009.
    # The server may close while the message is still being sent: either call can see it.
    with pytest.raises(websockets.ConnectionClosed) as closed:
        await bad.send(bytes(3_500_000))
        await asyncio.wait_for(bad.recv(), 5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009, closed.value
    for ws in (good, mute):
        await ws.close()


def test_misbehaving_clients_get_errors_and_others_are_unaffected(server) -> None:
    asyncio.run(_misbehave(server))


def test_on_query_mode_grounds_the_newest_frame_once(server) -> None:
    async def go() -> None:
        async with websockets.connect(f"ws://{server}/ws") as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "mode": "on_query"}))
            await ws.recv()
            frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
            for i in range(5):
                await ws.send(stream_client.frame_message(i, frame, 1, b"", 0))
            await asyncio.sleep(0.3)
            await ws.send(json.dumps({"type": "query", "query": "the mug"}))
            msgs = [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(2)]
            results = [m for m in msgs if m["type"] == "result"]
            assert len(results) == 1 and results[0]["frame_id"] == 4, msgs
            with pytest.raises(asyncio.TimeoutError):
                await asyncio.wait_for(ws.recv(), 0.5)  # no more results without a new query

    asyncio.run(go())


def test_waiting_for_a_query_is_not_an_error_and_a_missing_depth_is_said_once(server, data) -> None:
    frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()

    async def quiet(ws, seconds: float = 0.5) -> None:
        with pytest.raises(asyncio.TimeoutError):
            m = await asyncio.wait_for(ws.recv(), seconds)
            pytest.fail(f"unexpected message {m}")

    async def go() -> None:
        # on_query, the paper's way: frames before the first query are the normal state.
        async with websockets.connect(f"ws://{server}/ws") as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "mode": "on_query"}))
            assert json.loads(await ws.recv())["type"] == "config"
            for i in range(5):
                await ws.send(stream_client.frame_message(i, frame, 1, b"", 0))
            await quiet(ws)
            await ws.send(json.dumps({"type": "query", "query": "the mug"}))
            answers = [json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] for _ in range(2)]
            assert sorted(answers) == ["config", "result"], answers
        # continuous: one notice (not an error) that frames wait for a query, then one that
        # clouds need depth, and results all along.
        async with websockets.connect(f"ws://{server}/ws", max_size=None) as ws:
            await ws.recv()
            for i in range(3):
                await ws.send(stream_client.frame_message(i, frame, 1, b"", 0))
            notice = json.loads(await asyncio.wait_for(ws.recv(), 5))
            assert notice["type"] == "notice" and notice["reason"] == "needs_query" and "config" in notice["message"], notice
            await quiet(ws)
            await ws.send(json.dumps({"type": "config", "query": "the mug", "clouds": True}))
            assert json.loads(await ws.recv())["type"] == "config"
            got = []
            for i in range(3, 6):
                await ws.send(stream_client.frame_message(i, frame, 1, b"", 0))
                got.append(json.loads(await asyncio.wait_for(ws.recv(), 5)))
                if got[-1]["type"] == "notice":
                    got.append(json.loads(await asyncio.wait_for(ws.recv(), 5)))
            kinds = [(m["type"], m.get("reason")) for m in got]
            assert kinds.count(("notice", "needs_depth")) == 1 and kinds.count(("result", None)) == 3, kinds
            assert not any(m["type"] == "error" for m in got), got

    asyncio.run(go())


def test_connection_cap(zsg) -> None:
    p, addr = start(zsg, "--max-ws", "1")
    try:

        async def go() -> None:
            async with websockets.connect(f"ws://{addr}/ws") as first:
                await first.recv()
                with pytest.raises(websockets.InvalidStatus) as e:
                    await websockets.connect(f"ws://{addr}/ws")
                assert e.value.response.status_code == 503

        asyncio.run(go())
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_sixteen_clients_that_only_answer_pings_are_all_closed_at_the_idle_timeout(zsg) -> None:
    # Pings every second, idle after 2: the library's pongs must not keep the slots.
    p, addr = start(zsg, "--ws-idle-s", "2", "--ws-ping-s", "1", "--max-ws", "16")
    try:

        async def idle_client() -> tuple[int, str, float]:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()  # hello
                t = asyncio.get_running_loop().time()
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    await asyncio.wait_for(ws.recv(), timeout=6)
                return closed.value.rcvd.code, closed.value.rcvd.reason, asyncio.get_running_loop().time() - t

        async def go() -> None:
            ends = await asyncio.gather(*(idle_client() for _ in range(16)))
            assert all((code, reason) == (1000, "idle timeout") for code, reason, _ in ends), ends
            assert all(1.5 < after < 4.5 for _, _, after in ends), ends
            # Every slot is free again.
            again = [await websockets.connect(f"ws://{addr}/ws") for _ in range(16)]
            hellos = [json.loads(await ws.recv())["type"] for ws in again]
            assert hellos == ["hello"] * 16, hellos
            for ws in again:
                await ws.close()

        asyncio.run(go())
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_a_client_that_sends_frames_but_never_reads_loses_its_slot_after_the_write_timeout(zsg, data) -> None:
    p, addr = start(zsg, "--max-ws", "1", "--ws-write-timeout-s", "2", "--ws-max-message", "3000000")
    frames = stream_client.load_frames(data, "png", with_depth=True)
    try:

        async def go() -> None:
            loop = asyncio.get_running_loop()
            # max_queue=1: the library stops reading once one message waits, so TCP fills up.
            stalled = await websockets.connect(f"ws://{addr}/ws", max_size=None, max_queue=1)
            await stalled.send(json.dumps({"type": "config", "query": "the red mug", "clouds": True}))
            with pytest.raises(websockets.InvalidStatus):
                await websockets.connect(f"ws://{addr}/ws")  # the one slot is taken
            start_t, freed_after = loop.time(), None
            for i in range(2000):  # it keeps sending: frames must not keep the slot either
                try:
                    await asyncio.wait_for(stalled.send(frame_message(i, frames[i % len(frames)])), 1)
                except (TimeoutError, websockets.ConnectionClosed):
                    pass
                await asyncio.sleep(1 / 60)
                if i % 15 == 14:
                    try:
                        other = await websockets.connect(f"ws://{addr}/ws")
                    except websockets.InvalidStatus:
                        continue
                    assert json.loads(await other.recv())["type"] == "hello"
                    await other.close()
                    freed_after = loop.time() - start_t
                    break
            assert freed_after is not None, "the slot never came free"
            # TCP buffers take some seconds of results to fill; then the 2 s write timeout.
            assert freed_after < 20, freed_after

        asyncio.run(go())
    finally:
        p.terminate()
        p.wait(timeout=10)


def masked(opcode: int, payload: bytes) -> bytes:
    """One client-to-server WebSocket frame (FIN set, masked as RFC 6455 requires of clients)."""
    n = len(payload)
    size = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else bytes([0x80 | 127]) + struct.pack(">Q", n)
    key = os.urandom(4)
    body = (np.frombuffer(payload, np.uint8) ^ np.resize(np.frombuffer(key, np.uint8), n)).tobytes()
    return bytes([0x80 | opcode]) + size + key + body


def test_a_raw_client_that_never_reads_nor_closes_gives_its_slot_back_within_the_write_timeout(zsg, data) -> None:
    """A client as a bad network or a hostile one breaks it: a small receive buffer, frames sent
    and nothing ever read, the socket never closed. Its slot must come back at most the write
    timeout after its last frame (plus a grounding and a connect), not when it closes."""
    timeout_s = 2
    p, addr = start(zsg, "--max-ws", "1", "--ws-write-timeout-s", str(timeout_s), "--ws-max-message", "3000000")
    host, port = addr.rsplit(":", 1)
    frames = stream_client.load_frames(data, "png", with_depth=True)
    stalled = socket.socket()
    try:
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect((host, int(port)))
        stalled.sendall(
            f"GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {base64.b64encode(os.urandom(16)).decode()}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        assert stalled.recv(12) == b"HTTP/1.1 101"  # the last read: nothing more is read from here on
        stalled.sendall(masked(1, json.dumps({"type": "config", "query": "the red mug", "clouds": True}).encode()))
        # Frames with depth and clouds on for 3 s (every result carries a PLY), then silence.
        stalled.settimeout(1)
        began = last_frame = time.monotonic()
        i = 0
        while last_frame - began < 3:
            try:
                stalled.sendall(masked(2, frame_message(i, frames[i % len(frames)])))
            except (TimeoutError, OSError):
                break  # the server has stopped reading it, or dropped it
            last_frame, i = time.monotonic(), i + 1
            time.sleep(1 / 30)

        async def next_client() -> float:
            while True:
                try:
                    async with websockets.connect(f"ws://{addr}/ws", max_size=None) as ws:
                        assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "hello"
                        await ws.send(json.dumps({"type": "config", "query": "the red mug"}))
                        assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "config"
                        await ws.send(frame_message(0, frames[0][0]))
                        result = json.loads(await asyncio.wait_for(ws.recv(), 10))
                        assert result["type"] == "result", result
                        return time.monotonic() - last_frame
                except websockets.InvalidStatus as e:
                    assert e.response.status_code == 503
                    await asyncio.sleep(0.2)

        served_after = asyncio.run(asyncio.wait_for(next_client(), 30))
        assert stalled.fileno() != -1, "the stalled client's socket must still be open here"
        assert served_after <= timeout_s + 2, f"the slot came back {served_after:.1f} s after the stalled client's last frame"
    finally:
        stalled.close()
        p.terminate()
        p.wait(timeout=10)


def test_a_frame_that_fails_to_decode_hands_the_count_of_frames_it_replaced_to_the_next_result(zsg) -> None:
    p, addr = start(zsg, "--test-inference-delay-ms", "400")
    frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
    try:

        async def go() -> None:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "config", "query": "the mug"}))
                await ws.recv()
                await ws.send(stream_client.frame_message(0, frame, 1, b"", 0))
                await asyncio.sleep(0.15)  # frame 0 is in inference
                await ws.send(stream_client.frame_message(1, frame, 1, b"", 0))
                await ws.send(stream_client.frame_message(2, b"not a png", 1, b"", 0))  # replaces frame 1
                first = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert (first["type"], first["frame_id"], first["skipped"]) == ("result", 0, 0), first
                error = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert (error["type"], error["frame_id"], error["error_type"]) == ("error", 2, "invalid_image"), error
                await ws.send(stream_client.frame_message(3, frame, 1, b"", 0))
                last = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert (last["type"], last["frame_id"]) == ("result", 3), last
                assert last["skipped"] == 1, f"frame 1 was replaced and never grounded: {last}"

        asyncio.run(go())
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_each_result_announcing_a_ply_is_followed_by_it_even_when_the_reader_stalls(server, data) -> None:
    frames = stream_client.load_frames(data, "png", with_depth=True)

    async def go() -> None:
        # A reader slower than the results: the library buffers one message, TCP fills up, and
        # the server's queue to this stream runs full, a place freeing now and then.
        async with websockets.connect(f"ws://{server}/ws", max_size=None, max_queue=1) as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "query": "the red mug", "clouds": True}))
            messages = []

            async def read_slowly() -> None:
                while True:
                    try:
                        messages.append(await asyncio.wait_for(ws.recv(), 3))
                    except TimeoutError:
                        return
                    await asyncio.sleep(0.02)

            reader = asyncio.create_task(read_slowly())
            for i in range(240):
                await ws.send(frame_message(i, frames[i % len(frames)]))
                await asyncio.sleep(1 / 60)
            await reader
        results = 0
        for k, m in enumerate(messages):
            if isinstance(m, bytes):
                assert k > 0 and isinstance(messages[k - 1], str) and json.loads(messages[k - 1]).get("ply"), f"a PLY at {k} without its result"
                assert m.startswith(b"ply\n"), m[:20]
                continue
            event = json.loads(m)
            if event.get("ply"):
                results += 1
                assert k + 1 < len(messages) and isinstance(messages[k + 1], bytes), f"result {event['frame_id']} announced a PLY that did not follow"
        assert results >= 5, f"only {results} results with clouds"

    asyncio.run(go())


def test_sigterm_lets_the_result_in_flight_out_then_closes_streams_with_1001(zsg) -> None:
    """A robot mid-stream when the server is stopped: the frame being grounded is answered, then
    the stream closes with 1001 (going away) and the server exits."""
    p, addr = start(zsg, "--test-inference-delay-ms", "800", "--max-wait-us", "0")
    try:

        async def go() -> None:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "config", "query": "mug"}))
                await ws.recv()
                frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
                await ws.send(stream_client.frame_message(7, frame, 1, b"", 0))
                await asyncio.sleep(0.3)  # the grounding is in flight (inference takes 800 ms)
                p.terminate()
                r = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert r["type"] == "result" and r["frame_id"] == 7, r
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    await asyncio.wait_for(ws.recv(), 5)
                assert closed.value.rcvd is not None and closed.value.rcvd.code == 1001, closed.value

        asyncio.run(go())
        assert p.wait(timeout=10) == 0
    finally:
        p.kill()
        p.wait()


def test_with_an_api_key_a_stream_needs_it_as_a_header_or_the_browsers_subprotocol(zsg) -> None:
    p, addr = start(zsg, "--api-key", "s3cret")
    try:

        async def go() -> None:
            with pytest.raises(websockets.InvalidStatus) as e:
                await websockets.connect(f"ws://{addr}/ws")
            assert e.value.response.status_code == 401
            async with websockets.connect(f"ws://{addr}/ws", additional_headers={"Authorization": "Bearer s3cret"}) as ws:
                assert json.loads(await ws.recv())["type"] == "hello"
            async with websockets.connect(f"ws://{addr}/ws", subprotocols=["zsg", "bearer.s3cret"]) as ws:
                assert ws.subprotocol == "zsg" and json.loads(await ws.recv())["type"] == "hello"
            with pytest.raises(websockets.InvalidStatus):
                await websockets.connect(f"ws://{addr}/ws", subprotocols=["zsg", "bearer.wrong"])

        asyncio.run(go())
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_a_capture_message_records_the_newest_frame_as_a_sample(zsg, tmp_path) -> None:
    p, addr = start(zsg, "--capture-dir", str(tmp_path / "captures"))
    frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
    try:

        async def go() -> None:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "capture", "boxes": [[10, 10, 50, 50]]}))
                e = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert e["type"] == "error" and "no frame" in e["error"], e
                # A valid message at the wrong moment is not called malformed.
                assert e["error_type"] == "invalid_message" and "not a control message" not in e["error"], e
                await ws.send(json.dumps({"type": "config", "query": "the mug", "mode": "on_query"}))
                await ws.recv()
                await ws.send(stream_client.frame_message(7, frame, 1, b"", 0))
                raw = bytes(range(256)) * (4 * 4 * 3 // 256) + bytes(4 * 4 * 3 % 256)
                await ws.send(stream_client.frame_message(8, raw, 2, bytes(4 * 4 * 2), 2, 4, 4))
                await asyncio.sleep(0.2)
                await ws.send(json.dumps({"type": "capture", "query": "the tiny frame", "boxes": [[0, 0, 2, 2]]}))
                got = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert got["type"] == "captured" and got["frame_id"] == 8, got
                assert (got["sample"]["width"], got["sample"]["query"], got["sample"]["depth"] is not None) == (4, "the tiny frame", True), got
                await ws.send(json.dumps({"type": "capture", "boxes": [[0, 0, 9, 9]]}))
                e = json.loads(await asyncio.wait_for(ws.recv(), 5))
                assert e["type"] == "error" and e["error_type"] == "invalid_field" and "outside" in e["error"], e

        asyncio.run(go())
        listing = json.loads(subprocess.run(["curl", "-sS", f"http://{addr}/captures"], check=True, capture_output=True).stdout)
        assert listing["count"] == 1 and listing["samples"][0]["boxes"] == [[0, 0, 2, 2]], listing
        assert (tmp_path / "captures" / listing["samples"][0]["image"]).read_bytes().startswith(b"\x89PNG")
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_a_stream_reports_depth_in_implausible_units_as_http_does(server, data) -> None:
    """Millimetre depth with `depth_scale: 1` puts the scene a kilometre away: the result says
    the units are likely wrong, as POST /ground's answer does."""
    rgb = sorted((data / "rgb").glob("*.png"))[0]
    depth = (data / "depth" / rgb.name).read_bytes()

    async def go() -> list[dict]:
        async with websockets.connect(f"ws://{server}/ws", max_size=None) as ws:
            await ws.recv()
            out = []
            for scale in (1000, 1):
                await ws.send(json.dumps({"type": "config", "query": "the mug", "mode": "on_query", "depth_scale": scale}))
                cfg = json.loads(await ws.recv())
                assert cfg["type"] == "config" and cfg["depth_scale"] == scale, cfg
                await ws.send(stream_client.frame_message(scale, rgb.read_bytes(), 1, depth, 1))
                await asyncio.sleep(0.2)
                await ws.send(json.dumps({"type": "query", "query": "the mug"}))
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                while msg["type"] == "config":  # the query's own settings answer comes first
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                assert msg["type"] == "result", msg
                out.append(msg)
            return out

    plausible, metres_as_units = asyncio.run(go())
    # Both frames came without intrinsics, so both answers also say the default camera's were used.
    assert not any("units are likely wrong" in w for w in plausible.get("warnings", [])), plausible
    assert any("units are likely wrong" in w for w in metres_as_units["warnings"]), metres_as_units


def test_a_stream_reports_a_grey_frame_and_an_unapplied_distortion_as_http_does(server, data) -> None:
    import cv2

    rgb = sorted((data / "rgb").glob("*.png"))[0]
    depth = (data / "depth" / rgb.name).read_bytes()
    grey = cv2.imencode(".png", cv2.imread(str(rgb), cv2.IMREAD_GRAYSCALE))[1].tobytes()
    distorted = {"width": 640, "height": 480, "K": [570, 0, 320, 0, 570, 240, 0, 0, 1], "D": [0.12, -0.3, 0, 0, 0]}

    async def result(ws, frame_id: int, image: bytes) -> dict:
        await ws.send(stream_client.frame_message(frame_id, image, 1, depth, 1))
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        while msg["type"] != "result":
            assert msg["type"] in ("config", "notice"), msg
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        return msg

    async def go() -> list[dict]:
        async with websockets.connect(f"ws://{server}/ws", max_size=None) as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "query": "the mug", "camera_info": distorted}))
            out = [await result(ws, 0, grey), await result(ws, 1, rgb.read_bytes())]
            await ws.send(json.dumps({"type": "config", "intrinsics": {"fx": 570, "fy": 570, "cx": 320, "cy": 240}}))
            out.append(await result(ws, 2, rgb.read_bytes()))
            return out

    grey_distorted, colour_distorted, colour_plain = asyncio.run(go())
    assert any("one channel" in w for w in grey_distorted["warnings"]) and any("distortion" in w for w in grey_distorted["warnings"]), grey_distorted
    assert [w for w in colour_distorted["warnings"] if "one channel" in w] == [] and any("distortion" in w for w in colour_distorted["warnings"]), colour_distorted
    assert "warnings" not in colour_plain, colour_plain


def test_a_stream_captures_only_with_an_administrators_key_and_grounds_with_the_grounding_one(zsg, tmp_path) -> None:
    p, addr = start(zsg, "--api-key", "ground-key", "--admin-key", "admin-key", "--capture-dir", str(tmp_path / "captures"))
    frame = (ROOT / "tests" / "data" / "clahe" / "scene_320x240_in.png").read_bytes()
    try:

        async def capture(key: str) -> dict:
            async with websockets.connect(f"ws://{addr}/ws", additional_headers={"Authorization": f"Bearer {key}"}) as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "config", "query": "the mug", "mode": "on_query"}))
                await ws.recv()
                await ws.send(stream_client.frame_message(1, frame, 1, b"", 0))
                await asyncio.sleep(0.2)
                await ws.send(json.dumps({"type": "capture", "boxes": [[10, 10, 50, 50]]}))
                return json.loads(await asyncio.wait_for(ws.recv(), 5))

        refused = asyncio.run(capture("ground-key"))
        assert refused["type"] == "error" and refused["error_type"] == "forbidden" and "ZSG_ADMIN_KEY" in refused["error"], refused
        assert asyncio.run(capture("admin-key"))["type"] == "captured"
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_a_phrase_whose_noun_the_model_cannot_read_is_never_found_on_the_stream(server, data) -> None:
    frame = (data / "rgb" / "000000.png").read_bytes()

    async def ask(ws, query: str) -> dict:
        await ws.send(json.dumps({"type": "query", "query": query}))
        echo = json.loads(await asyncio.wait_for(ws.recv(), 5))
        # Every query message is answered with the settings in force before its result.
        assert echo["type"] == "config" and echo["query"] == query, echo
        result = json.loads(await asyncio.wait_for(ws.recv(), 5))
        assert result["type"] == "result", result
        return result

    async def go() -> None:
        async with websockets.connect(f"ws://{server}/ws") as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "mode": "on_query"}))
            await ws.recv()
            await ws.send(stream_client.frame_message(1, frame, 1, b"", 0))
            await asyncio.sleep(0.2)
            assert (await ask(ws, "the red mug"))["found"] is True
            for query in ["xyzzy", "青い懐中電灯", "красная кружка"]:
                r = await ask(ws, query)
                assert (r["found"], r["boxes"], r["route"]) == (False, [], "unknown_noun"), r
                assert all(f'"{w}"' in r["warnings"][0] for w in r["unknown_words"]), r

    asyncio.run(go())


def test_a_raw_bgr_frame_said_to_be_bgr_is_answered_as_its_rgb_twin(server, data) -> None:
    import cv2

    bgr = cv2.imread(str(data / "rgb" / "000002.png"), cv2.IMREAD_COLOR)
    h, w = bgr.shape[:2]
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    async def answer(pixels: np.ndarray, order: str) -> dict:
        async with websockets.connect(f"ws://{server}/ws", max_size=None) as ws:
            await ws.recv()
            await ws.send(json.dumps({"type": "config", "mode": "on_query", "channel_order": order, "top_k": 3}))
            echo = json.loads(await ws.recv())
            assert echo["channel_order"] == order, echo
            await ws.send(stream_client.frame_message(1, pixels.tobytes(), 2, b"", 0, w, h))
            await asyncio.sleep(0.2)
            await ws.send(json.dumps({"type": "query", "query": "the red mug"}))
            await ws.recv()
            return json.loads(await asyncio.wait_for(ws.recv(), 5))

    async def go() -> None:
        as_rgb, as_bgr, unsaid = await answer(rgb, "rgb"), await answer(bgr, "bgr"), await answer(bgr, "rgb")
        assert as_bgr["boxes"] == as_rgb["boxes"] and as_bgr["found"] == as_rgb["found"], (as_rgb, as_bgr)
        # The same pixels read red-first are another picture: the answer moves.
        assert unsaid["boxes"] != as_rgb["boxes"], unsaid

    asyncio.run(go())


def test_the_config_echo_shows_the_default_bundles_thresholds_and_depth_units_in_force(zsg) -> None:
    bundle = ROOT / "models" / "zsg-lite-synth"
    manifest = json.loads((bundle / "manifest.json").read_text())
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(bundle)], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    try:

        async def go() -> dict:
            async with websockets.connect(f"ws://{addr}/ws") as ws:
                await ws.recv()
                await ws.send(json.dumps({"type": "config", "query": "the mug"}))
                return json.loads(await ws.recv())

        echo = asyncio.run(go())
        network = manifest["boxes"]["confidence"]["min_confidence"]
        photo = manifest["composed"]["confidence"]["min_confidence"]
        assert abs(echo["min_confidence"] - network) < 1e-6 and abs(echo["photo_min_confidence"] - photo) < 1e-6, echo
        assert echo["depth_scale"] == 1000 and echo["channel_order"] == "rgb", echo
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_the_example_client_takes_an_api_key_and_says_what_to_do_without_one(zsg, data, tmp_path) -> None:
    p, addr = start(zsg, "--api-key", "s3cret")
    try:
        client = [sys.executable, str(ROOT / "examples" / "stream_client.py"), "--url", f"ws://{addr}/ws", "--data", str(data), "--frames", "10", "--drain", "1"]
        env = {k: v for k, v in os.environ.items() if k != "ZSG_API_KEY"}
        refused = subprocess.run(client, capture_output=True, text=True, timeout=60, env=env)
        assert refused.returncode != 0 and "Traceback" not in refused.stderr, refused.stderr
        assert "401" in refused.stderr and "--api-key" in refused.stderr, refused.stderr
        out = tmp_path / "keyed.json"
        subprocess.run([*client, "--api-key", "s3cret", "--json-out", str(out)], check=True, timeout=60, env=env)
        assert json.loads(out.read_text())["summary"]["results"] > 0
        # From the environment too, and the raw BGR arrays an OpenCV program holds.
        out = tmp_path / "env.json"
        subprocess.run([*client, "--encoding", "raw_bgr", "--json-out", str(out)], check=True, timeout=60, env={**env, "ZSG_API_KEY": "s3cret"})
        got = json.loads(out.read_text())["summary"]
        assert got["results"] > 0 and not got["errors"], got
    finally:
        p.terminate()
        p.wait(timeout=10)
