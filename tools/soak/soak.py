"""Soak the server with mixed hostile uploads for a bounded time and report crashes and 5xx.

Starts `zsg serve` (core dumps allowed, so a crash leaves one), then for `--minutes` runs
`--workers` clients, each sending in turn a random one of: near-limit images and depth frames,
PNG metadata bombs (iCCP and zTXt chunks inflating to 256 MiB), truncated PNGs and JPEGs, a JPEG
header declaring a frame far over the pixel limit, random bytes, and normal requests. Prints the
answers by case and status, any 5xx other than 503/504, and whether (and how) the server died.

Usage: python tools/soak/soak.py [--minutes 30] [--workers 6] [--seed 0]
"""

from __future__ import annotations

import argparse
import collections
import random
import resource
import struct
import subprocess
import tempfile
import threading
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
from form import post

ROOT = Path(__file__).resolve().parents[2]


def chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_with(extra: bytes) -> bytes:
    """A 4x4 RGB PNG with `extra` chunks before its pixels."""
    raw = b"".join(b"\0" + bytes([90, 120, 150] * 4) for _ in range(4))
    ihdr = struct.pack(">IIBBBBB", 4, 4, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + extra + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def payloads(rng: np.random.Generator) -> dict[str, dict[str, tuple[str, bytes, str]]]:
    """Every case's form parts."""
    bomb = zlib.compress(b"\0" * (256 << 20), 9)
    side = 4096
    y, x = np.mgrid[0:side, 0:side]
    big_rgb = cv2.imencode(".png", np.stack([x % 256, y % 256, (x + y) % 256], -1).astype(np.uint8))[1].tobytes()
    big_depth = cv2.imencode(".png", ((x + y) % 4000 + 300).astype(np.uint16))[1].tobytes()
    jpeg = cv2.imencode(".jpg", (rng.random((480, 640, 3)) * 255).astype(np.uint8))[1].tobytes()
    png = cv2.imencode(".png", (rng.random((480, 640, 3)) * 255).astype(np.uint8))[1].tobytes()
    # A JPEG whose header declares 6300x6300 (SOF0 patched), with almost no data after it.
    sof = jpeg.find(b"\xff\xc0")
    declared = jpeg[: sof + 5] + struct.pack(">HH", 6300, 6300) + jpeg[sof + 9 : sof + 200]
    q = ("", b"the red mug", "text/plain")
    img = lambda b, ct="image/png": ("f", b, ct)  # noqa: E731
    return {
        "normal": {"image": img(jpeg, "image/jpeg"), "query": q},
        "near_limit_image_and_depth": {"image": img(big_rgb), "depth": ("d.png", big_depth, "image/png"), "query": q},
        "iccp_bomb": {"image": img(png_with(chunk(b"iCCP", b"x\0\0" + bomb))), "query": q},
        "ztxt_bomb": {"image": img(png_with(chunk(b"zTXt", b"k\0\0" + bomb))), "query": q},
        "truncated_png": {"image": img(png[: len(png) // 3]), "query": q},
        "truncated_jpeg": {"image": img(jpeg[: len(jpeg) // 2], "image/jpeg"), "query": q},
        "declared_huge_jpeg": {"image": img(declared, "image/jpeg"), "query": q},
        "random_bytes": {"image": img(rng.bytes(50_000), "application/octet-stream"), "query": q},
        "truncated_depth": {"image": img(jpeg, "image/jpeg"), "depth": ("d.png", big_depth[: len(big_depth) // 4], "image/png"), "query": q},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30)
    ap.add_argument("--workers", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zsg", type=Path, default=ROOT / "target" / "release" / "zsg", help="the server binary")
    a = ap.parse_args()
    cases = payloads(np.random.default_rng(a.seed))
    zsg = a.zsg
    core_ok = lambda: resource.setrlimit(resource.RLIMIT_CORE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))  # noqa: E731
    # Run in a directory of its own, outside the repository: a crash's core file lands there.
    crash_dir = Path(tempfile.mkdtemp(prefix="zsg-soak-"))
    p = subprocess.Popen([str(zsg), "serve", "--port", "0"], stdout=subprocess.PIPE, text=True, preexec_fn=core_ok, cwd=crash_dir)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    url = f"http://{addr}/ground"
    counts: collections.Counter = collections.Counter()
    lock = threading.Lock()
    until = time.time() + a.minutes * 60

    def worker(k: int) -> None:
        rng = random.Random(a.seed * 1000 + k)
        while time.time() < until and p.poll() is None:
            name = rng.choice(list(cases))
            code = post(url, cases[name])
            with lock:
                counts[(name, code)] += 1

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(a.workers)]
    start = time.time()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    died = p.poll()
    peak = next((line.split()[1] for line in Path(f"/proc/{p.pid}/status").read_text().splitlines() if line.startswith("VmHWM:")), "?") if died is None else "?"
    if died is None:
        p.terminate()
        p.wait(timeout=10)
    print(f"{sum(counts.values())} requests in {(time.time() - start) / 60:.1f} min with {a.workers} workers")
    for (name, code), n in sorted(counts.items()):
        print(f"  {name:28s} {code:4d}  x{n}")
    bad = {k: n for k, n in counts.items() if k[1] >= 500 and k[1] not in (503, 504) or k[1] == -1}
    print(f"5xx other than 503/504, or no answer: {sum(bad.values())}")
    print(f"server peak RSS: {int(peak) // 1024 if peak != '?' else '?'} MiB")
    print(f"core files, if any: {crash_dir}")
    print("server: " + ("died with " + (f"signal {-died}" if died < 0 else f"exit {died}") if died is not None else "alive to the end"))


if __name__ == "__main__":
    main()
