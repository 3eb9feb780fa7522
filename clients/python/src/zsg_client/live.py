"""A stream held open in the background, for code that is called back rather than iterating (a
robot's node, a control loop): `send_frame` offers the newest frame (one not yet sent is
replaced, so a slow link never builds a backlog), `ask` queues a phrase and returns a `Pending`
that its answer finishes, every result goes to `on_result`, and a lost connection is reopened
with back-off (said through `log`), its settings sent again and the last frame re-sent so that a
phrase asked meanwhile still has a frame to ground."""

from __future__ import annotations

import inspect
import json
import logging
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

from websockets.exceptions import ConnectionClosedOK, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from . import ply
from .errors import ZsgError, error
from .stream import Frame, Result, frame_message, result_of

_LOGGER = logging.getLogger("zsg_client.live")


class Pending:
    """A phrase sent to be grounded in the newest frame; finished with its `result` or `error`."""

    def __init__(self, query: str, top_k: int) -> None:
        self.query, self.top_k = query, top_k
        self.result: Result | None = None
        self.error: ZsgError | None = None
        self.sent_at = 0.0  # when it went out, for its deadline
        self._done = threading.Event()

    def wait(self, timeout: float | None = None) -> bool:
        """Whether it is finished (waiting at most `timeout` seconds)."""
        return self._done.wait(timeout)

    def _finish(self, result: Result | None, err: ZsgError | None = None) -> None:
        self.result, self.error = result, err
        self._done.set()


# Called with every result (`on_result(result)`), or with the result and the phrase it answers
# (`on_result(result, pending)`; None for a continuous-mode result no phrase waited for): the
# callback's own parameters say which. It runs on the stream's reader thread: hand long work
# elsewhere. What it raises is logged with its traceback; the stream and the phrase go on.
OnResult = Callable[[Result], None] | Callable[[Result, Pending | None], None]
# Called with a level ("debug", "info", "warn", "error") and a sentence.
Log = Callable[[str, str], None]


def _log_to_logging(level: str, text: str) -> None:
    _LOGGER.log({"debug": logging.DEBUG, "info": logging.INFO, "error": logging.ERROR}.get(level, logging.WARNING), text)


def _takes_two(on_result: Callable[..., None]) -> bool:
    """Whether the callback takes the phrase too (two positional parameters, or any number)."""
    try:
        params = inspect.signature(on_result).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: the documented two
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return any(p.kind == p.VAR_POSITIONAL for p in params) or len(positional) >= 2


class Live:
    """One stream to `url`, kept open until `close`; `settings` (the protocol's `config` fields)
    go out on every connect. An answer overdue by `timeout` seconds fails its phrase; at most
    `max_waiting` phrases wait their turn (while the server is away, say): a newer one fails the
    oldest, whose answer would come too late to matter."""

    def __init__(
        self,
        url: str,
        headers: dict[str, str],
        settings: dict[str, Any],
        on_result: OnResult,
        log: Log | None = None,
        timeout: float = 10.0,
        backoff: float = 0.5,
        max_backoff: float = 5.0,
        max_waiting: int = 8,
    ) -> None:
        self.url, self.headers = url, headers
        self.settings = {k: v for k, v in settings.items() if v is not None}
        self.on_result, self.log, self.timeout = on_result, log or _log_to_logging, timeout
        self._with_pending = _takes_two(on_result)
        self.backoff, self.max_backoff, self.max_waiting = backoff, max_backoff, max_waiting
        self.model: str | None = None  # the served bundle, as the server's hello names it
        self.config: dict[str, Any] = {}  # the settings in force, as the server last echoed them
        self._cv = threading.Condition()
        self._ws: ClientConnection | None = None
        self._frame: bytes | None = None  # the newest frame not yet sent
        self._controls: list[str] = []  # settings changes, sent before the next frame
        self._last_sent: bytes | None = None  # re-sent after a reconnect
        self._queue: deque[Pending] = deque()
        self._inflight: Pending | None = None  # one phrase at a time: each result names its phrase
        self._top_k = int(self.settings.get("top_k", 1))  # as the server has it now
        self._next_id = 0
        self._stopped = False
        self._threads = [threading.Thread(target=self._read_loop, daemon=True), threading.Thread(target=self._write_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def __enter__(self) -> Live:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    # ------------------------------------------------------------------ what the caller calls

    def send_frame(self, frame: Frame, frame_id: int | None = None, timestamp_us: int | None = None) -> int:
        """Offers a frame (as `Stream.send` takes them), replacing one still waiting to be sent;
        its id (counted here unless given: pass your own to find the frame a result names) and
        its capture time (now unless given) come back in its result."""
        with self._cv:
            if frame_id is None:
                frame_id = self._next_id
            self._next_id = frame_id + 1
        message = frame_message(frame_id, frame, timestamp_us, self.settings.get("channel_order"))
        with self._cv:
            self._frame = message
            self._cv.notify_all()
        return frame_id

    def configure(self, **settings: Any) -> None:
        """Changes settings (e.g. the camera's intrinsics), now and on every reconnect."""
        settings = {k: v for k, v in settings.items() if v is not None}
        with self._cv:
            self.settings.update(settings)
            self._controls.append(json.dumps({"type": "config", **settings}))
            self._cv.notify_all()

    def ask(self, query: str, top_k: int | None = None) -> Pending:
        """Queues a phrase for the newest frame; the `Pending` is finished when its answer comes,
        or fails (an error answer, or none within `timeout`)."""
        pending = Pending(query, top_k or int(self.settings.get("top_k", 1)))
        with self._cv:
            self._queue.append(pending)
            dropped = self._queue.popleft() if len(self._queue) > self.max_waiting else None
            self._cv.notify_all()
        if dropped is not None:
            dropped._finish(None, error(0, "queue_full", f"dropped unanswered: {self.max_waiting} newer phrases were waiting (is zsg-serve reachable?)"))
        return pending

    def close(self) -> None:
        """Ends the stream; phrases still waiting fail."""
        with self._cv:
            self._stopped = True
            ws = self._ws
            waiting = list(self._queue) + ([self._inflight] if self._inflight else [])
            self._queue.clear()
            self._inflight = None
            self._cv.notify_all()
        if ws is not None:
            ws.close()
        for p in waiting:
            p._finish(None, error(0, "stream_closed", "the stream was closed before this phrase was answered"))

    # ------------------------------------------------------------------ connecting and reading

    def _connect(self) -> ClientConnection:
        try:
            # Entered by hand: the connection lives until it breaks or `close`, not a `with` block.
            ws = connect(self.url, additional_headers=self.headers, max_size=None, open_timeout=10).__enter__()
        except InvalidStatus as e:
            body = (e.response.body or b"").decode(errors="replace")
            try:
                body = json.loads(body)["error"]
            except (ValueError, KeyError, TypeError):
                pass
            raise ConnectionError(f"HTTP {e.response.status_code}: {body}") from None
        hello = json.loads(ws.recv(timeout=10))
        if hello.get("type") != "hello":
            ws.close()
            raise ConnectionError(f"expected the server's hello, got {hello}")
        self.model = hello.get("model")
        with self._cv:
            # Every setting goes now; changes made from here on follow as their own messages.
            settings, self._controls = dict(self.settings), []
        ws.send(json.dumps({"type": "config", **settings}))
        return ws

    def _read_loop(self) -> None:
        backoff, was_connected = self.backoff, False
        while not self._stopped:
            try:
                ws = self._connect()
            except Exception as e:  # any failure to connect is retried the same way
                if self._stopped:
                    return
                self.log("warn" if was_connected or backoff >= 2 else "info", f"zsg-serve at {self.url} is not answering ({e}); retrying in {backoff:.1f} s")
                time.sleep(backoff)
                backoff = min(backoff * 2, self.max_backoff)
                continue
            self.log("info", f"connected to zsg-serve at {self.url} (model {self.model})")
            backoff, was_connected = self.backoff, True
            with self._cv:
                self._ws, self._top_k = ws, int(self.settings.get("top_k", 1))
                if self._frame is None and self._last_sent is not None:
                    self._frame = self._last_sent
                self._cv.notify_all()
            idled = False
            try:
                self._read(ws)
            except ConnectionClosedOK as e:
                # The server closes a stream that sent nothing for a while (its slot is for those
                # who send): not a fault; it is opened again when there is something to send.
                idled = e.rcvd is not None and e.rcvd.reason == "idle timeout"
                if not idled and not self._stopped:
                    # A server going away (a restart, a shutdown) is a lost stream to whoever reads the log.
                    self.log("warn", f"lost the stream to zsg-serve at {self.url}: it closed the stream ({e}); reconnecting")
            except Exception as e:  # a lost connection is reopened whatever broke it
                if not self._stopped:
                    self.log("warn", f"lost the stream to zsg-serve at {self.url} ({e or type(e).__name__}); reconnecting")
            with self._cv:
                self._ws = None
                # The phrase in flight may not have been answered: ask it again on the next stream.
                if self._inflight is not None:
                    self._queue.appendleft(self._inflight)
                    self._inflight = None
            ws.close()
            if idled:
                self.log("debug", "zsg-serve closed the idle stream; it reopens with the next frame or phrase")
                with self._cv:
                    self._cv.wait_for(lambda: self._stopped or self._frame is not None or bool(self._queue) or bool(self._controls))

    def _read(self, ws: ClientConnection) -> None:
        waiting: Result | None = None  # a result whose PLY comes next
        while not self._stopped:
            msg = ws.recv()
            if isinstance(msg, bytes):
                if waiting is not None:
                    self._answer(Result(**{**waiting.__dict__, "cloud": ply.read(msg)}))
                    waiting = None
                continue
            m = json.loads(msg)
            kind = m.get("type")
            if kind == "result":
                result = result_of(m)
                if m.get("ply"):
                    waiting = result
                else:
                    self._answer(result)
            elif kind == "error":
                self._error(m)
            elif kind == "notice":
                # Not an error: why frames get no result or no cloud yet (said once per stream).
                self.log("info", f"zsg-serve: {m.get('message')}")
            elif kind == "config":
                self.config = m

    def _answer(self, result: Result) -> None:
        with self._cv:
            pending = self._inflight
            if pending is not None and result.answer.query == pending.query:
                self._inflight = None
                self._cv.notify_all()
            else:
                pending = None
        try:
            if self._with_pending:
                self.on_result(result, pending)  # type: ignore[call-arg]
            else:
                self.on_result(result)  # type: ignore[call-arg]
        except Exception:  # the caller's bug is the caller's: said, and the stream goes on
            self.log("error", f"on_result raised (the stream goes on):\n{traceback.format_exc()}")
        finally:
            if pending is not None:
                pending._finish(result)

    def _error(self, m: dict[str, Any]) -> None:
        err = error(0, m.get("error_type", "error"), m.get("error", ""))
        # A frame's error (it names the frame) is not the phrase's: the phrase waits for the next.
        pending = None
        if m.get("frame_id") is None:
            with self._cv:
                pending, self._inflight = self._inflight, None
                self._cv.notify_all()
        if pending is not None:
            pending._finish(None, err)
        else:
            self.log("warn", f"zsg-serve said {err.error_type}: {err.message}")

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
                ws = self._ws
                out: list[bytes | str] = list(self._controls)
                self._controls = []
                if self._frame is not None:
                    out.append(self._frame)
                    self._last_sent, self._frame = self._frame, None
                if self._queue and self._inflight is None:
                    pending = self._inflight = self._queue.popleft()
                    # Its deadline runs from its first sending: asking it again after a reconnect
                    # does not give it more time.
                    pending.sent_at = pending.sent_at or time.monotonic()
                    if pending.top_k != self._top_k:
                        out.append(json.dumps({"type": "config", "top_k": pending.top_k}))
                        self._top_k = pending.top_k
                    out.append(json.dumps({"type": "query", "query": pending.query}))
            try:
                assert ws is not None
                for m in out:
                    ws.send(m)
            except Exception as e:  # the reader sees the broken stream and reopens it
                self.log("debug", f"send failed ({e}); the stream will be reopened")

    def _ready(self) -> bool:
        return self._ws is not None and (self._frame is not None or bool(self._controls) or (bool(self._queue) and self._inflight is None))

    def _expire(self) -> None:
        """Fails a phrase whose answer is overdue (the caller holds the lock)."""
        pending = self._inflight
        if pending is not None and time.monotonic() - pending.sent_at > self.timeout:
            self._inflight = None
            pending._finish(None, error(0, "timeout", f"no answer from zsg-serve within {self.timeout:g} s"))
            self._cv.notify_all()


__all__ = ["Live", "Log", "OnResult", "Pending"]
