"""Draws a contact sheet of a `zsg synth` dataset: each scene with its queries and target boxes.

Usage: python tools/contact_sheet.py DATASET_DIR OUT.png [--scenes N] [--cols C] [--depth]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

COLOURS = [(0, 220, 255), (255, 120, 0), (60, 255, 60), (255, 0, 255)]


def tile(ds: Path, scene: dict, samples: list[dict], width: int, show_depth: bool) -> np.ndarray:
    img = cv2.imread(str(ds / scene["image"]), cv2.IMREAD_COLOR)
    if show_depth:
        d = cv2.imread(str(ds / scene["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        vis = cv2.applyColorMap(np.clip(255 - (d - 400) / 12, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        vis[d == 0] = 0
        img = np.concatenate([img, vis], axis=1)
    scale = width / img.shape[1]
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    lines = []
    for k, s in enumerate(samples[:4]):
        col = COLOURS[k % len(COLOURS)]
        for b in s["boxes"]:
            x1, y1, x2, y2 = (int(round(v * scale)) for v in b)
            cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), col, 2)
        lines.append((f"{s['query']}  [{s['target_kind']}/{s['needs']}]", col))
    band = np.full((18 * len(lines) + 24, img.shape[1], 3), 30, np.uint8)
    cv2.putText(band, f"{scene['scene']} {scene['style']}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    for i, (text, col) in enumerate(lines):
        cv2.putText(band, text, (6, 36 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
    return np.concatenate([img, band], axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--cols", type=int, default=4)
    ap.add_argument("--width", type=int, default=420)
    ap.add_argument("--depth", action="store_true", help="show the depth frame beside each RGB frame")
    a = ap.parse_args()
    scenes = [json.loads(line) for line in (a.dataset / "scenes.jsonl").read_text().splitlines() if line.strip()][: a.scenes]
    by_scene: dict[str, list[dict]] = defaultdict(list)
    for line in (a.dataset / "samples.jsonl").read_text().splitlines():
        if line.strip():
            s = json.loads(line)
            by_scene[s.get("scene", "")].append(s)
    tiles = [tile(a.dataset, sc, by_scene[sc["scene"]], a.width, a.depth) for sc in scenes]
    h = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    while len(tiles) % a.cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + a.cols], axis=1) for i in range(0, len(tiles), a.cols)]
    cv2.imwrite(str(a.out), np.concatenate(rows, axis=0))


if __name__ == "__main__":
    main()
