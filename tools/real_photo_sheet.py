"""Draws a sheet of the real-photo evaluation set with the model's answers: for each query its
photograph, the labelled box (white) and the server's answer (green: right at IoU >= 0.5; red:
wrong; for an absent-object query, "not found" is right), hits and misses both.

Each answer comes from `zsg ground` (the server's own preprocessing, decoding and "not found"
threshold) on the bundle, so a right box under the threshold counts as a miss here.

Usage: python tools/real_photo_sheet.py OUT.png [--model models/zsg-lite-synth] [--half test]
       [--cols 6] [--width 260]
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SET = ROOT / "tests" / "data" / "real_photos"
WHITE, GREEN, RED = (255, 255, 255), (60, 220, 60), (40, 40, 235)


def iou(a: list[float], b: list[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def answer(zsg: Path, model: Path, image: Path, query: str) -> dict:
    out = subprocess.run([str(zsg), "ground", "--model", str(model), "--image", str(image), "--query", query], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def tile(img: np.ndarray, s: dict, a: dict, width: int) -> tuple[np.ndarray, bool]:
    scale = width / img.shape[1]
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    px = lambda b: [int(round(v * scale)) for v in b]
    target = None
    if s["boxes"]:
        target = [min(b[0] for b in s["boxes"]), min(b[1] for b in s["boxes"]), max(b[2] for b in s["boxes"]), max(b[3] for b in s["boxes"])]
        x1, y1, x2, y2 = px(target)
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), WHITE, 2)
    got = a["boxes"][0] if a["boxes"] else None
    if s.get("absent"):
        hit = got is None
    else:
        hit = got is not None and iou([got["x1"], got["y1"], got["x2"], got["y2"]], target) >= 0.5
    colour = GREEN if hit else RED
    if got is not None:
        x1, y1, x2, y2 = px([got["x1"], got["y1"], got["x2"], got["y2"]])
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), colour, 2)
    conf = a.get("best_confidence")
    verdict = ("right" if hit else "wrong") + ("" if got is not None else ", not found") + (f", conf {conf:.2f}" if conf is not None else "")
    band = np.full((40, img.shape[1], 3), 30, np.uint8)
    cv2.putText(band, s["query"][:38], (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, colour, 1, cv2.LINE_AA)
    cv2.putText(band, verdict, (4, 33), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (200, 200, 200), 1, cv2.LINE_AA)
    return np.concatenate([img, band], axis=0), hit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "zsg-lite-synth")
    ap.add_argument("--half", choices=["val", "test"], default="test")
    ap.add_argument("--zsg", type=Path, default=ROOT / "target" / "release" / "zsg")
    ap.add_argument("--cols", type=int, default=6)
    ap.add_argument("--width", type=int, default=260)
    a = ap.parse_args()
    d = SET / a.half
    samples = [json.loads(line) for line in (d / "samples.jsonl").read_text().splitlines() if line.strip()]
    tiles, hits = [], 0
    for s in samples:
        t, hit = tile(cv2.imread(str(d / s["image"])), s, answer(a.zsg, a.model, d / s["image"], s["query"]), a.width)
        tiles.append(t)
        hits += hit
    h = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    while len(tiles) % a.cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + a.cols], axis=1) for i in range(0, len(tiles), a.cols)]
    cv2.imwrite(str(a.out), np.concatenate(rows, axis=0), [cv2.IMWRITE_JPEG_QUALITY, 80])
    print(f"{a.out}: {hits} of {len(samples)} right ({a.half} half, {a.model.name})")


if __name__ == "__main__":
    main()
