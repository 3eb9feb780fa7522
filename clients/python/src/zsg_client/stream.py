"""The WebSocket stream (docs/websocket.md) as an iterator: frames go out as the caller's iterable
yields them (the server keeps only the newest: latest frame wins), results, notices and errors
come back as typed events, and a dropped connection is reopened with back-off, its settings sent
again."""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from . import ply
from .errors import StreamClosed, error
from .images import depth_bytes
from .models import Answer, from_json

MAGIC, VERSION = b"ZSGF", 1


@dataclass(frozen=True)
class Result:
    """A frame's answer."""

    frame_id: int
    timestamp_us: int
    latency_ms: float
    skipped: int
    answer: Answer
    cloud: tuple[np.ndarray, np.ndarray] | None = None
    # The result message as the server sent it.
    raw: dict[str, Any] | None = None


def result_of(message: dict[str, Any]) -> Result:
    """A `result` message read (its cloud, when it has one, comes in the next message)."""
    head = {k: message[k] for k in ("frame_id", "timestamp_us", "latency_ms", "skipped")}
    return Result(**head, answer=from_json(Answer, message), raw=message)


@dataclass(frozen=True)
class Notice:
    """Not an error: why frames get no result or cloud yet (`needs_query`, `needs_depth`), or
    that the client reconnected (`reconnected`)."""

    reason: str
    message: str


@dataclass(frozen=True)
class StreamError:
    """Something the client sent could not be done; the stream goes on."""

    error_type: str
    message: str
    frame_id: int | None = None

    def exception(self) -> Exception:
        return error(0, self.error_type, self.message)


Event = Result | Notice | StreamError
# A frame: a uint8 array (sent raw, in the stream's `channel_order`, which must be said), encoded bytes (JPEG or
# PNG), or either with its depth (a uint16 array or 16-bit PNG bytes).
Frame = np.ndarray | bytes | tuple[np.ndarray | bytes, np.ndarray | bytes]


def encode_frame(frame_id: int, rgb: bytes, rgb_code: int, depth: bytes, depth_code: int, width: int = 0, height: int = 0, timestamp_us: int | None = None) -> bytes:
    """A frame message from its payloads and the protocol's codes (RGB: 0 JPEG, 1 PNG, 2 raw;
    depth: 0 none, 1 16-bit PNG, 2 raw u16), as the 36-byte little-endian header says them; the
    capture time is now unless given."""
    stamp = time.time_ns() // 1000 if timestamp_us is None else timestamp_us
    header = MAGIC + struct.pack("<BBBBQQHHII", VERSION, rgb_code, depth_code, 0, frame_id, stamp, width, height, len(rgb), len(depth))
    return header + rgb + depth


def frame_message(frame_id: int, frame: Frame, timestamp_us: int | None = None, channel_order: str | None = None) -> bytes:
    """The message of one frame, its encodings read off what it is (depth goes raw beside a raw
    frame of its own size, as a 16-bit PNG otherwise). An array goes raw, in the stream's
    `channel_order` setting, which must be said (as `Client.ground` asks of an array)."""
    rgb, depth = frame if isinstance(frame, tuple) else (frame, None)
    w = h = 0
    if isinstance(rgb, np.ndarray):
        if channel_order not in ("rgb", "bgr"):
            raise ValueError("say which channel order the stream's arrays hold: open it with channel_order='rgb', or 'bgr' for OpenCV's")
        h, w = rgb.shape[:2]
        rgb_code, rgb_bytes = 2, np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    else:
        rgb_code, rgb_bytes = (1 if rgb[:4] == b"\x89PNG" else 0), rgb
    if depth is None:
        depth_code, depth_data = 0, b""
    elif isinstance(depth, np.ndarray) and depth.dtype == np.uint16 and depth.shape == (h, w) and w:
        depth_code, depth_data = 2, np.ascontiguousarray(depth, dtype="<u2").tobytes()
    elif isinstance(depth, np.ndarray):
        depth_code, depth_data = 1, depth_bytes(depth)[0]
    else:
        depth_code, depth_data = 1, depth
    return encode_frame(frame_id, rgb_bytes, rgb_code, depth_data, depth_code, w, h, timestamp_us)


class Stream:
    """One stream; use it as a context manager. `reconnects` tries to reopen a dropped stream,
    waiting `backoff`, then twice as long, and so on."""

    def __init__(self, url: str, headers: dict[str, str], settings: dict[str, Any], reconnects: int = 5, backoff: float = 0.5) -> None:
        self.url, self.headers, self.settings = url, headers, {k: v for k, v in settings.items() if v is not None}
        self.reconnects, self.backoff = reconnects, backoff
        self.ws: ClientConnection | None = None
        self.model: str | None = None
        self.config: dict[str, Any] = {}

    def __enter__(self) -> Stream:
        self._open()
        return self

    def __exit__(self, *_: object) -> None:
        self._close()

    def _close(self) -> None:
        if self.ws is not None:
            self.ws.close()
            self.ws = None

    def _open(self) -> None:
        self._close()
        try:
            # Entered by hand: the connection lives as long as this stream, not a `with` block.
            self.ws = connect(self.url, additional_headers=self.headers, max_size=None).__enter__()
        except InvalidStatus as e:
            body = e.response.body or b""
            try:
                b = json.loads(body)
                raise error(e.response.status_code, b["error_type"], b["error"]) from None
            except (ValueError, KeyError):
                raise error(e.response.status_code, "http_error", body.decode(errors="replace")) from None
        self.model = json.loads(self.ws.recv())["model"]
        if self.settings:
            self.configure(**self.settings)

    def configure(self, **settings: Any) -> dict[str, Any]:
        """Changes settings (the protocol's `config` fields); the settings now in force."""
        assert self.ws is not None, "use the stream as a context manager"
        self.settings.update({k: v for k, v in settings.items() if v is not None})
        self.ws.send(json.dumps({"type": "config", **settings}))
        while True:
            m = json.loads(self.ws.recv())
            if m["type"] == "config":
                self.config = m
                return m
            if m["type"] == "error":
                raise error(422, m["error_type"], m["error"])

    def ask(self, query: str) -> None:
        """Sets the query; in `on_query` mode, grounds the newest frame with it (its `config`
        echo updates `config`, its result comes from `send`). Callable from the frames' iterable."""
        assert self.ws is not None, "use the stream as a context manager"
        self.ws.send(json.dumps({"type": "query", "query": query}))

    def _reopen(self) -> bool:
        for attempt in range(self.reconnects):
            time.sleep(self.backoff * 2**attempt)
            try:
                self._open()
                return True
            except (OSError, ConnectionClosed, InvalidStatus):
                continue
            except Exception as e:  # an error answer: the server is there but refuses
                if getattr(e, "status", 0) in (503,):
                    continue
                raise
        return False

    def send(self, frames: Iterable[Frame], drain: float = 2.0) -> Iterator[Event]:
        """Sends `frames` as the iterable yields them (pace it to the camera) and yields every
        event until the last frame's result, or `drain` seconds without a message after it."""
        assert self.ws is not None, "use the stream as a context manager"
        done = threading.Event()
        lost = threading.Event()
        last_id = -1
        refused: list[Exception] = []  # a frame that cannot be sent as given: raised to the caller

        def sender() -> None:
            nonlocal last_id
            try:
                for i, f in enumerate(frames):
                    while lost.is_set() and not done.is_set():
                        time.sleep(0.01)
                    try:
                        message = frame_message(i, f, channel_order=self.settings.get("channel_order"))
                    except (ValueError, TypeError) as e:
                        refused.append(e)
                        return
                    try:
                        assert self.ws is not None
                        self.ws.send(message)
                        last_id = i
                    except ConnectionClosed:
                        lost.set()
            finally:
                done.set()

        thread = threading.Thread(target=sender, daemon=True)
        thread.start()
        expect_ply: Result | None = None
        quiet_since: float | None = None
        while True:
            if refused:
                raise refused[0]
            try:
                msg = self.ws.recv(timeout=0.25)
            except TimeoutError:
                if done.is_set():
                    quiet_since = quiet_since or time.monotonic()
                    if time.monotonic() - quiet_since > drain:
                        return
                continue
            except ConnectionClosed:
                if done.is_set() and not lost.is_set():
                    return
                if not self._reopen():
                    raise StreamClosed(f"the stream to {self.url} closed and could not be reopened after {self.reconnects} tries") from None
                lost.clear()
                yield Notice("reconnected", "the stream was reopened and its settings sent again; frames sent meanwhile were lost")
                continue
            quiet_since = None
            if isinstance(msg, bytes):
                if expect_ply is not None:
                    yield Result(**{**expect_ply.__dict__, "cloud": ply.read(msg)})
                    finished = done.is_set() and expect_ply.frame_id == last_id
                    expect_ply = None
                    if finished:
                        return
                continue
            m = json.loads(msg)
            kind = m["type"]
            if kind == "result":
                result = result_of(m)
                if m.get("ply"):
                    expect_ply = result
                    continue
                yield result
                if done.is_set() and result.frame_id == last_id:
                    return
            elif kind == "notice":
                yield Notice(m["reason"], m["message"])
            elif kind == "error":
                yield StreamError(m["error_type"], m["error"], m.get("frame_id"))
            elif kind == "config":
                self.config = m


__all__ = ["Event", "Frame", "Notice", "Result", "Stream", "StreamError", "encode_frame", "frame_message", "result_of"]
