"""Building one of a bundle's parts that are too large to commit (the trunk, the classifier):
made on each machine from pinned packages, and kept only when its SHA-256 is the one the
bundle's manifest records, so every machine serves the same bytes."""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path


def build_checked(bundle: Path, part: str, build: Callable[[Path], str], pins: str) -> int:
    """Builds `composed.<part>` of the bundle's manifest with `build(out) -> SHA-256` unless the
    file is there with the recorded digest; removes a result with another digest (`pins` says
    what would differ). Returns the exit status."""
    spec = json.loads((bundle / "manifest.json").read_text())["composed"][part]
    out = bundle / spec["file"]
    if out.exists() and hashlib.sha256(out.read_bytes()).hexdigest() == spec["sha256"]:
        return 0
    digest = build(out)
    if digest != spec["sha256"]:
        out.unlink()
        print(f"{out}: built with SHA-256 {digest}, but the manifest records {spec['sha256']}: {pins} differ from the ones it was made with", file=sys.stderr)
        return 1
    print(f"{out}: built, SHA-256 matches the manifest")
    return 0
