"""The formats shared with the server, typed at the boundary: a dataset sample (dataset format v1,
docs/dataset.md; `src/dataset.rs` on the Rust side) and a bundle manifest (the README's "The
model bundle"; `src/model/manifest.rs`), with their format versions in one place. Records are
checked when read, so a malformed file fails where it is read, naming the file and line."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

# Versions this code writes; readers accept these and refuse newer ones.
DATASET_FORMAT_VERSION = 1
BUNDLE_FORMAT_VERSION = 1

TARGET_KINDS = ("category", "attribute", "spatial", "plural")
NEEDS = ("category", "colour", "position")


class FormatError(ValueError):
    """A record that does not follow its format."""


def _need(cond: bool, where: str, what: str) -> None:
    if not cond:
        raise FormatError(f"{where}: {what}")


@dataclass(frozen=True)
class Sample:
    """One image-query pair with its answer (dataset format v1)."""

    id: str
    image: str
    width: int
    height: int
    query: str
    # Target boxes [x1, y1, x2, y2] in pixels; several for plural queries, none when absent.
    boxes: list[list[float]]
    version: int = DATASET_FORMAT_VERSION
    depth: str | None = None
    depth_scale: float = 1000.0
    intrinsics: dict | None = None
    target_kind: str = "category"
    needs: str = "category"
    disambiguation: bool = False
    heldout_words: bool = False
    zero_shot: bool = False
    absent: bool = False
    style: str | None = None
    split: str | None = None
    scene: str | None = None
    reference: dict | None = None
    # Fields this version does not know, kept so a rewrite loses nothing.
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def from_json(d: dict, where: str = "sample") -> Sample:
        """A checked sample from its JSON object; `where` names it in errors (file:line)."""
        _need(isinstance(d, dict), where, "a sample is a JSON object")
        version = d.get("version", DATASET_FORMAT_VERSION)
        _need(isinstance(version, int) and version <= DATASET_FORMAT_VERSION, where, f"format version {version} is newer than {DATASET_FORMAT_VERSION}")
        for key in ("id", "image", "width", "height", "query", "boxes"):
            _need(key in d, where, f"the `{key}` field is missing")
        _need(isinstance(d["width"], int) and isinstance(d["height"], int) and d["width"] > 0 and d["height"] > 0, where, "width and height are positive integers")
        boxes = d["boxes"]
        _need(
            isinstance(boxes, list) and all(isinstance(b, list) and len(b) == 4 and all(isinstance(v, int | float) and math.isfinite(v) for v in b) for b in boxes),
            where,
            "boxes are [x1, y1, x2, y2] lists of numbers",
        )
        _need(all(b[0] < b[2] and b[1] < b[3] for b in boxes), where, "each box has x1 < x2 and y1 < y2")
        kind, needs = d.get("target_kind", "category"), d.get("needs", "category")
        _need(kind in TARGET_KINDS, where, f"target_kind {kind!r} is not one of {TARGET_KINDS}")
        _need(needs in NEEDS, where, f"needs {needs!r} is not one of {NEEDS}")
        _need(bool(boxes) or bool(d.get("absent")), where, "a sample without boxes must say `absent: true`")
        known = {f.name for f in fields(Sample)} - {"extra"}
        return Sample(**{k: v for k, v in d.items() if k in known}, extra={k: v for k, v in d.items() if k not in known})

    def to_json(self) -> dict:
        """The JSON object, unknown fields included, defaults of optional fields left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "extra":
                continue
            v = getattr(self, f.name)
            if v is not None or f.name in ("id", "image"):
                out[f.name] = v
        return {**out, **self.extra}


@dataclass(frozen=True)
class AnchorSpec:
    """The manifest's anchor layout: per feature map (level by level, row-major) and cell, every
    ratio (outer) with every scale (inner)."""

    ratios: list[float]
    scales: list[float]
    anchor_scale: float
    feature_maps: list[list[int]]
    per_cell: int

    def count(self) -> int:
        return sum(h * w for h, w in self.feature_maps) * self.per_cell


@dataclass(frozen=True)
class Manifest:
    """A bundle's manifest.json: the parts the training side reads typed, the rest as written."""

    name: str
    model: str
    image: dict
    clahe: dict
    words: dict
    anchors: AnchorSpec
    boxes: dict
    inputs: dict
    outputs: dict
    format: str = "zsg-bundle"
    format_version: int = BUNDLE_FORMAT_VERSION
    network: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @staticmethod
    def from_json(d: dict, where: str = "manifest.json") -> Manifest:
        _need(d.get("format") == "zsg-bundle", where, '`format` is not "zsg-bundle"')
        version = d.get("format_version")
        _need(isinstance(version, int) and version <= BUNDLE_FORMAT_VERSION, where, f"format_version {version} is newer than {BUNDLE_FORMAT_VERSION}")
        a = d["anchors"]
        spec = AnchorSpec(ratios=list(a["ratios"]), scales=list(a["scales"]), anchor_scale=float(a["anchor_scale"]), feature_maps=[list(m) for m in a["feature_maps"]], per_cell=int(a["per_cell"]))
        _need(spec.per_cell == len(spec.ratios) * len(spec.scales), where, "anchors.per_cell must be len(ratios) * len(scales)")
        known = {f.name for f in fields(Manifest)} - {"anchors"}
        return Manifest(anchors=spec, **{k: v for k, v in d.items() if k in known})
