"""Golden CLAHE outputs from OpenCV (`cv2.createCLAHE(clipLimit, tileGridSize).apply`), the
reference the server's Rust CLAHE is tested against. A test-time reference only.

Usage: python tools/make_clahe_goldens.py tests/data/clahe
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np


def plane(w: int, h: int, seed: int, lo: int, hi: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = lo + (hi - lo) * (0.5 + 0.5 * np.sin(x / (w / 5)) * np.cos(y / (h / 3)))
    for _ in range(6):
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        img[y0 : y0 + h // 5, x0 : x0 + w // 6] = rng.uniform(lo, hi)
    img += rng.normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


CASES = [
    ("scene_320x240", 320, 240, 1, 30, 200, 2.0, (8, 8)),
    ("dark_300x300", 300, 300, 2, 5, 60, 2.0, (8, 8)),
    ("odd_97x61", 97, 61, 3, 80, 140, 3.5, (4, 6)),
    ("wide_odd_121x40", 121, 40, 4, 0, 255, 1.0, (8, 8)),
    ("noclip_64x48", 64, 48, 5, 90, 110, 0.0, (8, 8)),
    ("strong_160x120", 160, 120, 6, 100, 130, 8.0, (3, 5)),
]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    meta = []
    for name, w, h, seed, lo, hi, clip, grid in CASES:
        src = plane(w, h, seed, lo, hi)
        dst = cv2.createCLAHE(clipLimit=clip, tileGridSize=grid).apply(src)
        cv2.imwrite(str(out / f"{name}_in.png"), src)
        cv2.imwrite(str(out / f"{name}_out.png"), dst)
        meta.append({"name": name, "clip_limit": clip, "tiles_x": grid[0], "tiles_y": grid[1]})
    (out / "cases.json").write_text(json.dumps({"opencv": cv2.__version__, "cases": meta}, indent=2) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
