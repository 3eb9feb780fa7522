"""The server's answers as dataclasses, field for field as `openapi/openapi.json` names them (a
test fails when the two drift apart). Fields the server adds later are ignored when read, so an
older client keeps working against a newer server."""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def from_json(cls: type[T], data: Any) -> T:
    """`data` (decoded JSON) read as the dataclass `cls`, nested dataclasses and lists of them included."""
    return cls(**{name: _value(hint, data[name]) for name, hint in _fields(cls) if name in data})


@functools.cache
def _fields(cls: type) -> tuple[tuple[str, Any], ...]:
    """Each field's name and type (resolving the annotations once: it is the slow part)."""
    hints = typing.get_type_hints(cls)
    return tuple((f.name, hints[f.name]) for f in dataclasses.fields(cls))


def _value(hint: Any, v: Any) -> Any:
    if v is None:
        return None
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return _value(inner[0], v) if len(inner) == 1 else v
    if origin is list:
        (item,) = typing.get_args(hint)
        return [_value(item, x) for x in v]
    if dataclasses.is_dataclass(hint):
        return from_json(hint, v)  # type: ignore[arg-type]
    return v


@dataclass(frozen=True)
class ImageSize:
    """Size of the uploaded image (upright, after its EXIF orientation)."""

    width: int
    height: int
    exif_orientation: int | None = None


@dataclass(frozen=True)
class Timing:
    """Where the time went, in milliseconds."""

    preprocess: float
    queue: float
    inference: float
    total: float
    decode: float = 0.0
    detector: float = 0.0
    trunk: float = 0.0
    classifier: float = 0.0
    network: float = 0.0
    matching: float = 0.0
    cloud: float = 0.0


@dataclass(frozen=True)
class OrientedBox:
    """The object's oriented 3-D box (camera optical frame, metres), for grasping: its full
    lengths along its axes, and its orientation as a unit quaternion (x, y, z, w)."""

    centre: list[float]
    extents: list[float]
    rotation: list[float]


@dataclass(frozen=True)
class SupportPlane:
    """The plane the object stands on: `normal · p + offset = 0`, and the object's top above it."""

    normal: list[float]
    offset: float
    height: float


@dataclass(frozen=True)
class Cloud:
    """A summary of the object's 3-D points (the points themselves: `Client.cloud_points`)."""

    points: int
    centroid: list[float]
    min: list[float]
    max: list[float]
    oriented_box: OrientedBox | None = None
    support_plane: SupportPlane | None = None


@dataclass(frozen=True)
class ObjectBox:
    """One of the objects a plural answer is made of."""

    x1: float
    y1: float
    x2: float
    y2: float
    score: float


@dataclass(frozen=True)
class Rle:
    """A mask in COCO's compressed run-length encoding (`pycocotools.mask.decode` reads it as it is)."""

    size: list[int]  # height, width
    counts: str

    def array(self) -> np.ndarray:
        """The mask as an H×W NumPy bool array."""
        h, w = self.size
        runs, x, shift, more = [], 0, 0, False
        for ch in self.counts.encode():
            c = ch - 48
            x |= (c & 0x1F) << shift
            shift += 5
            more = bool(c & 0x20)
            if not more:
                if c & 0x10:
                    x |= -1 << shift
                runs.append(x + runs[-2] if len(runs) > 2 else x)
                x, shift = 0, 0
        flat = np.zeros(h * w, bool)
        at = 0
        for i, n in enumerate(runs):
            if i % 2:
                flat[at : at + n] = True
            at += n
        # The runs go down each column in turn.
        return flat.reshape(w, h).T


@dataclass(frozen=True)
class Box:
    """A box of the answer, in the uploaded image's pixels."""

    x1: float
    y1: float
    x2: float
    y2: float
    score: float
    confidence: float | None = None
    objects: list[ObjectBox] = field(default_factory=list)
    cloud: Cloud | None = None
    cloud_error: str | None = None
    # With `mask=True` and a cloud: the pixels the object's cloud was cut from (`mask.array()`).
    mask: Rle | None = None

    @property
    def xyxy(self) -> tuple[float, float, float, float]:
        return (self.x1, self.y1, self.x2, self.y2)


@dataclass(frozen=True)
class Answer:
    """The answer to one phrase on one frame (`POST /ground`, a stream's result)."""

    query: str
    tokens: list[str]
    unknown_words: list[str]
    image: ImageSize
    boxes: list[Box]
    found: bool
    model: str
    route: str
    batch_size: int
    timing_ms: Timing
    best_confidence: float | None = None
    noun: str | None = None
    classes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # The frame gate's probability that the frame is a rendered scene (bundles with a gate).
    render_probability: float | None = None

    @property
    def best(self) -> Box | None:
        """The best box, when one was found."""
        return self.boxes[0] if self.found and self.boxes else None


@dataclass(frozen=True)
class CapturedSample:
    """A fine-tuning sample recorded by `POST /captures` or a stream's capture."""

    id: str
    query: str
    boxes: list[list[float]]
    width: int
    height: int
    image: str
    depth: str | None = None
    taught: str | None = None


@dataclass(frozen=True)
class CaptureList:
    """The capture set."""

    dir: str
    count: int
    bytes: int
    limits: dict[str, Any]
    samples: list[CapturedSample]


@dataclass(frozen=True)
class ModelInfo:
    """The bundle in service."""

    model: str
    model_name: str
    model_dir: str
    input_size: list[int]
    clahe: bool
    vocabulary: int
    max_query_tokens: int
    anchors: int
    precision: str
    provenance: dict[str, Any]
    composed: dict[str, Any] | None = None


@dataclass(frozen=True)
class JobStatus:
    """A fine-tuning job: its state, progress (stage, step, loss, ETA; the report at the end) and message."""

    id: int
    state: str
    progress: dict[str, Any]
    message: str
    dir: str
    new_model: str | None = None
    warnings: list[str] = field(default_factory=list)


# Each dataclass and the OpenAPI schema it mirrors.
SCHEMAS: dict[type, str] = {
    ImageSize: "ImageSize",
    Timing: "Timing",
    OrientedBox: "OrientedBoxOut",
    SupportPlane: "SupportPlaneOut",
    Cloud: "CloudOut",
    ObjectBox: "ObjectBox",
    Rle: "Rle",
    Box: "BoxOut",
    Answer: "GroundResponse",
    CapturedSample: "CapturedSample",
    CaptureList: "CaptureList",
    ModelInfo: "ModelInfo",
    JobStatus: "JobStatus",
}
