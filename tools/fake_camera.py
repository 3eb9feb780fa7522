"""A video for Chromium's fake camera (`--use-file-for-fake-video-capture=FILE.y4m`) made from a
dataset's frames, each shown for `--repeat` video frames: the demo page's live-webcam mode
driven by rendered scenes instead of a webcam (the browser test does this).

    python tools/fake_camera.py --data DIR --out camera.y4m [--frames 8] [--repeat 5] [--fps 10]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2


def frames(data: Path, count: int) -> list[Path]:
    """The first `count` distinct images the dataset's samples name, in file order."""
    seen: list[Path] = []
    for line in (data / "samples.jsonl").read_text().splitlines():
        if line.strip():
            p = data / json.loads(line)["image"]
            if p not in seen:
                seen.append(p)
    if not seen:
        raise SystemExit(f"{data}/samples.jsonl names no images")
    return seen[:count]


def write_y4m(images: list[Path], out: Path, width: int, height: int, repeat: int, fps: int) -> None:
    """Planar 4:2:0 frames behind a YUV4MPEG2 header, as Chromium's file capture reads them."""
    with out.open("wb") as f:
        f.write(f"YUV4MPEG2 W{width} H{height} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        for p in images:
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None:
                raise SystemExit(f"cannot read {p}")
            yuv = cv2.cvtColor(cv2.resize(bgr, (width, height), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2YUV_I420)
            for _ in range(repeat):
                f.write(b"FRAME\n")
                f.write(yuv.tobytes())


def main() -> None:
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--data", type=Path, required=True, help="a dataset directory (e.g. from `zsg synth`)")
    a.add_argument("--out", type=Path, required=True, help="the .y4m file written")
    a.add_argument("--frames", type=int, default=8, help="distinct images taken")
    a.add_argument("--repeat", type=int, default=5, help="video frames each image is shown for")
    a.add_argument("--fps", type=int, default=10)
    a.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (even numbers)")
    args = a.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    write_y4m(frames(args.data, args.frames), args.out, w, h, args.repeat, args.fps)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
