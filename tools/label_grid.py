"""Helps label boxes by hand: draws a pixel grid over an image, and the labelled boxes on it.

Read a box's extent off the grid (lines every `--step` pixels of the stored image, numbered
in the margins), write it into `samples.jsonl`, then run this again: every sample of that
image is drawn with its query, so a wrong label shows.

Usage: python tools/label_grid.py DATASET_DIR IMAGE_ID OUT.png [--step 20] [--zoom 1.5]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

COLOURS = [(0, 220, 255), (255, 120, 0), (60, 255, 60), (255, 0, 255), (0, 0, 255), (255, 255, 0)]
MARGIN = 34


def grid(img: np.ndarray, step: int, zoom: float) -> np.ndarray:
    """The image enlarged by `zoom` in a white margin, with grid lines every `step` source pixels."""
    h, w = img.shape[:2]
    big = cv2.resize(img, (round(w * zoom), round(h * zoom)), interpolation=cv2.INTER_LINEAR)
    out = np.full((big.shape[0] + 2 * MARGIN, big.shape[1] + 2 * MARGIN, 3), 255, np.uint8)
    out[MARGIN:-MARGIN, MARGIN:-MARGIN] = big
    for v in range(0, max(w, h) + 1, step):
        major = v % (2 * step) == 0
        col = (0, 0, 0) if major else (128, 128, 128)
        p = MARGIN + round(v * zoom)
        if v <= w:
            cv2.line(out, (p, MARGIN), (p, MARGIN + big.shape[0]), col, 1)
            if major:
                cv2.putText(out, str(v), (p - 10, MARGIN - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 200), 1)
        if v <= h:
            cv2.line(out, (MARGIN, p), (MARGIN + big.shape[1], p), col, 1)
            if major:
                cv2.putText(out, str(v), (2, p + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 200), 1)
    return out


def draw_samples(out: np.ndarray, samples: list[dict], zoom: float) -> np.ndarray:
    """Each sample's boxes in its own colour, and a legend of the queries below."""
    for k, s in enumerate(samples):
        col = COLOURS[k % len(COLOURS)]
        for b in s["boxes"]:
            x1, y1, x2, y2 = (MARGIN + round(v * zoom) for v in b)
            cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), col, 2)
            cv2.putText(out, str(k), (x1 + 3, y1 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 2)
    band = np.full((20 * len(samples) + 8, out.shape[1], 3), 30, np.uint8)
    for k, s in enumerate(samples):
        cv2.putText(band, f"{k}: {s['query']}  [{s.get('target_kind', 'category')}]", (6, 18 + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, COLOURS[k % len(COLOURS)], 1, cv2.LINE_AA)
    return np.concatenate([out, band], axis=0) if samples else out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("image_id", help="the image's file stem, e.g. fruits for rgb/fruits.jpg")
    ap.add_argument("out", type=Path)
    ap.add_argument("--step", type=int, default=20)
    ap.add_argument("--zoom", type=float, default=1.5)
    a = ap.parse_args()
    path = next(a.dataset.glob(f"rgb/{a.image_id}.*"), None)
    if path is None:
        raise SystemExit(f"no image rgb/{a.image_id}.* in {a.dataset}")
    samples = []
    if (a.dataset / "samples.jsonl").exists():
        for line in (a.dataset / "samples.jsonl").read_text().splitlines():
            if line.strip() and Path(json.loads(line)["image"]).stem == a.image_id:
                samples.append(json.loads(line))
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    cv2.imwrite(str(a.out), draw_samples(grid(img, a.step, a.zoom), samples, a.zoom))


if __name__ == "__main__":
    main()
