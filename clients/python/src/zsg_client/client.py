"""`Client` and `AsyncClient`: every route of zsg-serve as a method, answers as dataclasses,
clouds as NumPy arrays, errors as exceptions, 429 and 503 retried after the server's
`Retry-After`."""

from __future__ import annotations

import asyncio
import email
import email.policy
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from . import ply
from .errors import ZsgError, error
from .images import ChannelOrder, Image, depth_bytes, image_bytes
from .live import Live, Log, OnResult
from .models import Answer, CapturedSample, CaptureList, JobStatus, ModelInfo, from_json
from .stream import Stream

Intrinsics = tuple[float, float, float, float] | dict[str, float]
Progress = Callable[[JobStatus], None] | bool | None


@dataclass(frozen=True)
class Request:
    """One HTTP request, built once and sent (and re-sent on a retry) by either client."""

    method: str
    path: str
    admin: bool = False
    params: dict[str, str] | None = None
    data: dict[str, Any] | None = None
    files: list[tuple[str, tuple[str, bytes]]] | None = None
    json: Any = None


def _form(
    image: Image,
    query: str | Sequence[str],
    depth: Image | None,
    intrinsics: Intrinsics | None,
    camera_info: dict[str, Any] | None,
    depth_scale: float | None,
    channel_order: ChannelOrder | None,
    **options: Any,
) -> tuple[dict[str, Any], list[tuple[str, tuple[str, bytes]]]]:
    """The multipart form of `POST /ground` and `POST /captures`."""
    rgb, name = image_bytes(image, channel_order)
    files = [("image", (name, rgb))]
    queries = [query] if isinstance(query, str) else list(query)
    data: dict[str, Any] = {"query": queries}
    if depth is not None:
        data_, name_ = depth_bytes(depth)
        files.append(("depth", (name_, data_)))
    if intrinsics is not None:
        k = intrinsics if isinstance(intrinsics, dict) else dict(zip(("fx", "fy", "cx", "cy"), intrinsics))
        data.update({n: str(k[n]) for n in ("fx", "fy", "cx", "cy")})
    if camera_info is not None:
        data["camera_info"] = json.dumps(camera_info)
    if depth_scale is not None:
        data["depth_scale"] = str(depth_scale)
    for key, v in options.items():
        if v is not None:
            data[key] = json.dumps(v) if key == "boxes" else str(v).lower() if isinstance(v, bool) else str(v)
    return data, files


def _form_of(image: Image, query: str | Sequence[str], depth: Image | None, options: dict[str, Any]) -> tuple[dict[str, Any], list[tuple[str, tuple[str, bytes]]]]:
    """`_form` with the depth and colour options taken out of `options`, the rest sent as fields."""
    named = {k: options.pop(k, None) for k in ("intrinsics", "camera_info", "depth_scale", "channel_order")}
    return _form(image, query, depth, named["intrinsics"], named["camera_info"], named["depth_scale"], named["channel_order"], **options)


def _answer(body: Any) -> Answer | list[Answer]:
    if "answers" in body:
        return [from_json(Answer, a) for a in body["answers"]]
    return from_json(Answer, body)


def _parts(response: httpx.Response) -> tuple[Answer, tuple[np.ndarray, np.ndarray] | None]:
    """The answer and, when the box had one, its cloud, of a `format=multipart` response."""
    raw = b"Content-Type: " + response.headers["content-type"].encode() + b"\r\n\r\n" + response.content
    parts = list(email.message_from_bytes(raw, policy=email.policy.HTTP).iter_parts())
    answer = from_json(Answer, json.loads(parts[0].get_payload(decode=True)))
    cloud = ply.read(parts[1].get_payload(decode=True)) if len(parts) > 1 else None
    return answer, cloud


def bearer(key: str | None) -> dict[str, str]:
    """The `Authorization` header for a key (none without one)."""
    return {"Authorization": f"Bearer {key}"} if key else {}


def stream_url(url: str) -> str:
    """The stream's address for a server's: `http(s)://host:port` becomes `ws(s)://host:port/ws`;
    a `ws(s)://` address is taken as it is."""
    url = url.rstrip("/")
    if url.startswith(("ws://", "wss://")):
        return url
    return ("wss" if url.startswith("https") else "ws") + url[url.index(":") :] + "/ws"


class _Base:
    """What both clients share: the address, the keys, the retry rule."""

    def __init__(self, url: str, api_key: str | None, admin_key: str | None, retries: int) -> None:
        self.url = url.rstrip("/")
        self.api_key = api_key
        self.admin_key = admin_key
        self.retries = retries

    def _headers(self, admin: bool) -> dict[str, str]:
        return bearer((self.admin_key or self.api_key) if admin else self.api_key)

    def _check(self, r: httpx.Response) -> httpx.Response:
        if r.status_code < 400:
            return r
        try:
            body = r.json()
            kind, message = body["error_type"], body["error"]
        except (ValueError, KeyError):
            kind, message = "http_error", r.text[:500]
        raise error(r.status_code, kind, message, self._retry_after(r))

    @staticmethod
    def _retry_after(r: httpx.Response) -> float | None:
        try:
            return float(r.headers["retry-after"])
        except (KeyError, ValueError):
            return None

    def _wait(self, r: httpx.Response, attempt: int) -> float | None:
        """Seconds to wait before trying again, or None when the answer stands."""
        if r.status_code not in (429, 503) or attempt >= self.retries:
            return None
        return self._retry_after(r) or 0.25 * 2**attempt


class Client(_Base):
    """A zsg-serve server: `Client("http://127.0.0.1:8080", api_key=..., admin_key=...)`.

    `timeout` (seconds) bounds each request; 429 and 503 answers are retried `retries` times,
    after the server's `Retry-After` (or a doubling back-off); every other error answer raises
    its `zsg_client.errors` exception."""

    def __init__(self, url: str = "http://127.0.0.1:8080", api_key: str | None = None, admin_key: str | None = None, timeout: float = 30.0, retries: int = 3) -> None:
        super().__init__(url, api_key, admin_key, retries)
        self._http = httpx.Client(timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def _send(self, req: Request) -> httpx.Response:
        for attempt in range(self.retries + 1):
            r = self._http.request(req.method, self.url + req.path, params=req.params, data=req.data, files=req.files, json=req.json, headers=self._headers(req.admin))
            wait = self._wait(r, attempt)
            if wait is None:
                return self._check(r)
            time.sleep(wait)
        raise AssertionError("unreachable: the last attempt returns")

    def ground(
        self,
        image: Image,
        query: str | Sequence[str],
        *,
        depth: Image | None = None,
        intrinsics: Intrinsics | None = None,
        camera_info: dict[str, Any] | None = None,
        depth_scale: float | None = None,
        top_k: int | None = None,
        min_score: float | None = None,
        min_confidence: float | None = None,
        clahe: bool | None = None,
        channel_order: ChannelOrder | None = None,
        frames: str | None = None,
        mask: bool | None = None,
    ) -> Answer | list[Answer]:
        """The answer to a phrase (or, for a list of phrases, one answer each, the frame read once).

        `image`: a path, encoded bytes, a PIL image or a NumPy array (`channel_order` 'rgb' or
        'bgr' then required); `depth`: a path, bytes, a `uint16` array (millimetres, or
        `depth_scale` units per metre) or a float array (metres); `frames`: 'photo' for a
        camera's frames (the photograph route answers whatever the bundle's gate thinks), 'render'
        or 'auto' (the server's setting when left out); `mask`: with depth, each box with a cloud
        gets its mask (`box.mask.array()`, an H×W bool array)."""
        data, files = _form(
            image, query, depth, intrinsics, camera_info, depth_scale, channel_order, top_k=top_k, min_score=min_score, min_confidence=min_confidence, clahe=clahe, frames=frames, mask=mask
        )
        return _answer(self._send(Request("POST", "/ground", data=data, files=files)).json())

    def ground_with_cloud(self, image: Image, query: str, depth: Image, **options: Any) -> tuple[Answer, tuple[np.ndarray, np.ndarray] | None]:
        """The answer and the best box's points (N×3 float32) and colours (N×3 uint8) in one
        request (`format=multipart`); None for the cloud when nothing was found or it has no points."""
        data, files = _form_of(image, query, depth, options)
        return _parts(self._send(Request("POST", "/ground", params={"format": "multipart"}, data=data, files=files)))

    def cloud_points(self, image: Image, query: str, depth: Image, *, box: int = 0, **options: Any) -> tuple[np.ndarray, np.ndarray]:
        """Box `box`'s points and colours as arrays (`format=ply`)."""
        data, files = _form_of(image, query, depth, options)
        return ply.read(self._send(Request("POST", "/ground", params={"format": "ply", "box": str(box)}, data=data, files=files)).content)

    def info(self) -> dict[str, Any]:
        """`GET /info`: the model, its limits and the server's settings."""
        return self._send(Request("GET", "/info")).json()

    def capture(self, image: Image, query: str, boxes: Sequence[Sequence[float]], *, depth: Image | None = None, channel_order: ChannelOrder | None = None, **depth_options: Any) -> CapturedSample:
        """Records a fine-tuning sample (and, on a bundle with a prototype bank, teaches its object at once)."""
        data, files = _form(image, query, depth, depth_options.get("intrinsics"), depth_options.get("camera_info"), depth_options.get("depth_scale"), channel_order, boxes=[list(b) for b in boxes])
        return from_json(CapturedSample, self._send(Request("POST", "/captures", admin=True, data=data, files=files)).json())

    def captures(self) -> CaptureList:
        """The capture set."""
        return from_json(CaptureList, self._send(Request("GET", "/captures")).json())

    def delete_capture(self, sample_id: str) -> None:
        """Deletes a sample (and forgets what it taught)."""
        self._send(Request("DELETE", f"/captures/{sample_id}", admin=True))

    def finetune(
        self,
        *,
        steps: int | None = None,
        holdout_every: int | None = None,
        replay_scenes: int | None = None,
        holdout: str | None = None,
        progress: Progress = None,
        poll: float = 1.0,
        wait: bool = True,
    ) -> JobStatus:
        """Starts a fine-tuning job on the captures and, with `wait`, follows it to its end:
        `progress` is called with each status (True: a tqdm bar, `pip install zsg-client[progress]`)."""
        job = {k: v for k, v in {"steps": steps, "holdout_every": holdout_every, "replay_scenes": replay_scenes, "holdout": holdout}.items() if v is not None}
        status = from_json(JobStatus, self._send(Request("POST", "/finetune", admin=True, json=job)).json())
        report = _reporter(progress)
        while wait and status.state == "running":
            report(status)
            time.sleep(poll)
            status = self.job()
        report(status)
        return status

    def job(self) -> JobStatus:
        """The last fine-tuning job's status."""
        return from_json(JobStatus, self._send(Request("GET", "/finetune", admin=True)).json())

    def reload(self, bundle_dir: str | None = None) -> ModelInfo:
        """Puts a bundle in service (default: the serving one's files, re-read)."""
        return from_json(ModelInfo, self._send(Request("POST", "/model/reload", admin=True, json={"dir": bundle_dir} if bundle_dir else {})).json())

    def rollback(self) -> ModelInfo:
        """Puts the bundle that served before the last swap back in service."""
        return from_json(ModelInfo, self._send(Request("POST", "/model/rollback", admin=True)).json())

    def stream(self, query: str | None = None, **settings: Any) -> Stream:
        """A WebSocket stream (`with client.stream(query="the mug") as s: for event in s.send(frames)`);
        `settings` are the protocol's `config` fields (mode, top_k, clouds, channel_order, ...)."""
        return Stream(stream_url(self.url), bearer(self.api_key), dict(settings, query=query) if query else settings)

    def live(self, on_result: OnResult, *, log: Log | None = None, timeout: float = 10.0, **settings: Any) -> Live:
        """A stream kept open in the background for callback-driven code (`live.send_frame(frame)`
        from the camera's callback, `live.ask("the mug").wait()` from anywhere); `on_result` gets
        every result. In `on_query` mode (the default here) each phrase grounds the newest frame
        once; in `continuous` mode every frame is grounded with the last phrase. Close it (or use
        it as a context manager) when done."""
        return Live(stream_url(self.url), bearer(self.api_key), {"mode": "on_query", **settings}, on_result, log, timeout)


class AsyncClient(_Base):
    """`Client`'s routes as coroutines, on one `httpx.AsyncClient`."""

    def __init__(self, url: str = "http://127.0.0.1:8080", api_key: str | None = None, admin_key: str | None = None, timeout: float = 30.0, retries: int = 3) -> None:
        super().__init__(url, api_key, admin_key, retries)
        self._http = httpx.AsyncClient(timeout=timeout)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def _send(self, req: Request) -> httpx.Response:
        for attempt in range(self.retries + 1):
            r = await self._http.request(req.method, self.url + req.path, params=req.params, data=req.data, files=req.files, json=req.json, headers=self._headers(req.admin))
            wait = self._wait(r, attempt)
            if wait is None:
                return self._check(r)
            await asyncio.sleep(wait)
        raise AssertionError("unreachable: the last attempt returns")

    async def ground(self, image: Image, query: str | Sequence[str], **options: Any) -> Answer | list[Answer]:
        """As `Client.ground`."""
        data, files = _form_of(image, query, options.pop("depth", None), options)
        return _answer((await self._send(Request("POST", "/ground", data=data, files=files))).json())

    async def ground_with_cloud(self, image: Image, query: str, depth: Image, **options: Any) -> tuple[Answer, tuple[np.ndarray, np.ndarray] | None]:
        """As `Client.ground_with_cloud`."""
        data, files = _form_of(image, query, depth, options)
        return _parts(await self._send(Request("POST", "/ground", params={"format": "multipart"}, data=data, files=files)))

    async def info(self) -> dict[str, Any]:
        """As `Client.info`."""
        return (await self._send(Request("GET", "/info"))).json()


def _reporter(progress: Progress) -> Callable[[JobStatus], None]:
    if callable(progress):
        return progress
    if not progress:
        return lambda _: None
    from tqdm import tqdm

    bar = tqdm(total=0, unit="step")

    def show(status: JobStatus) -> None:
        p = status.progress or {}
        if p.get("steps"):
            bar.total = p["steps"]
        bar.n = p.get("step", bar.n)
        bar.set_description(p.get("stage", status.state))
        bar.refresh()
        if status.state != "running":
            bar.close()

    return show


__all__ = ["AsyncClient", "Client", "ZsgError"]
