"""The bridge's one WebSocket stream to zsg-serve (docs/websocket.md), kept open: it reconnects
with back-off when the server goes away and says so in the log, sends the newest frame only
(a frame not yet sent is replaced by a newer one, so a slow link never builds a backlog), and
sends one phrase at a time, each answered by the result for it. Knows nothing of ROS: frames
come in as bytes, answers go out through a callback."""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import websocket


@dataclass
class Request:
    """A phrase to ground in the newest frame; `done` is set with `result` (and `ply`) or `error`."""

    query: str
    top_k: int
    done: threading.Event = field(default_factory=threading.Event)
    result: dict | None = None
    ply: bytes | None = None
    error: str | None = None
    sent_at: float = 0.0

    def finish(self, result: dict | None, ply: bytes | None = None, error: str | None = None) -> None:
        self.result, self.ply, self.error = result, ply, error
        self.done.set()


# Signature of the answer callback: the result, its PLY (or None), the request it answers (None
# for a continuous-mode result no request waited for).
OnResult = Callable[[dict, "bytes | None", "Request | None"], None]


class Link:
    """A stream to zsg-serve at `url`; `settings` is the `config` message sent on every connect."""

    def __init__(self, url: str, api_key: str | None, settings: dict, on_result: OnResult, log: Callable[[str, str], None], timeout_s: float = 10.0) -> None:
        self.url, self.api_key, self.settings = url, api_key, dict(settings)
        self.on_result, self.log, self.timeout_s = on_result, log, timeout_s
        self._cv = threading.Condition()
        self._ws: websocket.WebSocket | None = None
        self._frame: bytes | None = None  # the newest frame not yet sent
        self._controls: list[str] = []  # settings changes, sent before the next frame
        self._last_sent: bytes | None = None  # re-sent after a reconnect, so a phrase has a frame to ground
        self._queue: deque[Request] = deque()
        self._inflight: Request | None = None
        self._top_k = int(settings.get("top_k", 1))
        self._stopped = False
        self.model: str | None = None
        self._threads = [threading.Thread(target=self._read_loop, daemon=True), threading.Thread(target=self._write_loop, daemon=True)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ what the node calls

    def send_frame(self, message: bytes) -> None:
        """Offers a frame; it replaces one still waiting to be sent."""
        with self._cv:
            self._frame = message
            self._cv.notify_all()

    def configure(self, **fields: object) -> None:
        """Changes stream settings (e.g. the camera's intrinsics), now and on every reconnect."""
        with self._cv:
            self.settings.update(fields)
            self._controls.append(json.dumps({"type": "config", **fields}))
            self._cv.notify_all()

    def ask(self, query: str, top_k: int | None = None) -> Request:
        """Queues a phrase; the returned request is finished when its answer comes (or fails)."""
        req = Request(query, top_k or int(self.settings.get("top_k", 1)))
        with self._cv:
            self._queue.append(req)
            self._cv.notify_all()
        return req

    def close(self) -> None:
        with self._cv:
            self._stopped = True
            ws = self._ws
            self._cv.notify_all()
        if ws is not None:
            ws.close()

    # ------------------------------------------------------------------ connection and reading

    def _connect(self) -> websocket.WebSocket:
        header = [f"Authorization: Bearer {self.api_key}"] if self.api_key else []
        # Longer than the server's ping interval: a silent server is a gone server.
        ws = websocket.create_connection(self.url, timeout=30, header=header, enable_multithread=True)
        hello = json.loads(ws.recv())
        if hello.get("type") != "hello":
            raise ConnectionError(f"expected the server's hello, got {hello}")
        self.model = hello.get("model")
        with self._cv:
            # Every setting goes now; changes made from here on follow as their own messages.
            settings, self._controls = dict(self.settings), []
        ws.send(json.dumps({"type": "config", **settings}))
        return ws

    def _read_loop(self) -> None:
        backoff, was_connected = 0.5, False
        while not self._stopped:
            try:
                ws = self._connect()
            except Exception as e:  # any failure to connect is retried the same way
                self.log("warn" if was_connected or backoff >= 2 else "info", f"zsg-serve at {self.url} is not answering ({e}); retrying in {backoff:.1f} s")
                time.sleep(backoff)
                backoff = min(backoff * 2, 5.0)
                continue
            self.log("info", f"connected to zsg-serve at {self.url} (model {self.model})")
            backoff, was_connected = 0.5, True
            with self._cv:
                self._ws, self._top_k = ws, int(self.settings.get("top_k", 1))
                if self._frame is None and self._last_sent is not None:
                    self._frame = self._last_sent
                self._cv.notify_all()
            try:
                self._read(ws)
            except Exception as e:  # a lost connection is reconnected whatever broke it
                if not self._stopped:
                    self.log("warn", f"lost the stream to zsg-serve at {self.url} ({e or type(e).__name__}); reconnecting")
            with self._cv:
                self._ws = None
                # The phrase in flight may not have been answered: ask it again on the next stream.
                if self._inflight is not None:
                    self._queue.appendleft(self._inflight)
                    self._inflight = None
            try:
                ws.close()
            except Exception:  # closing a broken socket may fail; it is gone either way
                pass

    def _read(self, ws: websocket.WebSocket) -> None:
        waiting: dict | None = None  # a result whose PLY comes next
        while not self._stopped:
            opcode, data = ws.recv_data()
            if opcode == websocket.ABNF.OPCODE_CLOSE:
                raise ConnectionError("the server closed the stream")
            if opcode == websocket.ABNF.OPCODE_BINARY:
                if waiting is not None:
                    self._answer(waiting, bytes(data))
                    waiting = None
                continue
            if opcode != websocket.ABNF.OPCODE_TEXT:
                continue
            m = json.loads(data)
            if m.get("type") == "result":
                if m.get("ply"):
                    waiting = m
                else:
                    self._answer(m, None)
            elif m.get("type") == "error":
                self._error(m)
            elif m.get("type") == "notice":
                # Not an error: why frames get no result or no cloud yet (said once per stream).
                self.log("info", f"zsg-serve: {m.get('message')}")

    def _answer(self, result: dict, ply: bytes | None) -> None:
        with self._cv:
            req = self._inflight
            if req is not None and result.get("query") == req.query:
                self._inflight = None
                self._cv.notify_all()
            else:
                req = None
        self.on_result(result, ply, req)
        if req is not None:
            req.finish(result, ply)

    def _error(self, m: dict) -> None:
        with self._cv:
            req, self._inflight = self._inflight, None
            self._cv.notify_all()
        text = f"{m.get('error_type')}: {m.get('error')}"
        if req is not None:
            req.finish(None, None, text)
        else:
            self.log("warn", f"zsg-serve said {text}")

    # ------------------------------------------------------------------ writing

    def _write_loop(self) -> None:
        while True:
            with self._cv:
                self._expire()
                while not self._stopped and not self._ready():
                    self._cv.wait(timeout=0.5)
                    self._expire()
                if self._stopped:
                    return
                ws, out = self._ws, self._controls
                self._controls = []
                if self._frame is not None:
                    out.append(self._frame)
                    self._last_sent, self._frame = self._frame, None
                if self._queue and self._inflight is None:
                    req = self._inflight = self._queue.popleft()
                    req.sent_at = time.monotonic()
                    if req.top_k != self._top_k:
                        out.append(json.dumps({"type": "config", "top_k": req.top_k}))
                        self._top_k = req.top_k
                    out.append(json.dumps({"type": "query", "query": req.query}))
            try:
                for m in out:
                    ws.send_binary(m) if isinstance(m, bytes) else ws.send(m)
            except Exception as e:  # the reader sees the broken stream and reconnects
                self.log("debug", f"send failed ({e}); the stream will be reopened")

    def _ready(self) -> bool:
        return self._ws is not None and (self._frame is not None or bool(self._controls) or (bool(self._queue) and self._inflight is None))

    def _expire(self) -> None:
        """Fails a phrase whose answer is overdue (the caller holds the lock)."""
        req = self._inflight
        if req is not None and time.monotonic() - req.sent_at > self.timeout_s:
            self._inflight = None
            req.finish(None, None, f"no answer from zsg-serve within {self.timeout_s:.0f} s")
            self._cv.notify_all()
