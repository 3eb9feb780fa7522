"""zsg-serve's Python client: `Client(url).ground(image, "the red mug")` → a typed `Answer`;
`cloud_points` / `ground_with_cloud` → the object's points as NumPy arrays; `stream` → results
of a camera's frames as an iterator; `live` → a stream kept open for callback-driven code (a
robot's node); captures, fine-tuning, reload and rollback; every error answer as its own
exception."""

from . import errors
from .client import AsyncClient, Client
from .errors import ZsgError
from .live import Live, Pending
from .models import Answer, Box, CapturedSample, CaptureList, Cloud, JobStatus, ModelInfo
from .stream import Notice, Result, Stream, StreamError

__all__ = [
    "Answer",
    "AsyncClient",
    "Box",
    "CaptureList",
    "CapturedSample",
    "Client",
    "Cloud",
    "JobStatus",
    "Live",
    "ModelInfo",
    "Notice",
    "Pending",
    "Result",
    "Stream",
    "StreamError",
    "ZsgError",
    "errors",
]
