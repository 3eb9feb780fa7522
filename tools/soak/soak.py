"""Soak the server with mixed hostile uploads for a bounded time and report crashes and 5xx.

Starts `zsg serve` (core dumps allowed, so a crash leaves one), then for `--minutes` runs
`--workers` clients, each sending in turn a random one of: near-limit images and depth frames,
PNG metadata bombs (iCCP and zTXt chunks inflating to 256 MiB), truncated PNGs and JPEGs, a JPEG
header declaring a frame far over the pixel limit, random bytes, and normal requests. Prints the
answers by case and status, any 5xx other than 503/504, and whether (and how) the server died.

With `--mix memory` it runs instead the mix that once took the server past 1 GiB: near-limit
RGB PNGs with 16-bit depth and intrinsics (clouds of millions of pixels), twice; a near-limit
16-bit RGBA PNG; a 64x64 PNG whose iCCP chunk inflates to 2 GiB; a truncated PNG; and a normal
request with depth answered as PLY. It samples the server's RSS every second and prints the
peak (VmHWM), the peak within the first 30 s and the README's ceiling beside it.

`--mix iccp` sends that iCCP bomb alone from every worker.

Usage: python tools/soak/soak.py [--minutes 30] [--workers 6] [--seed 0] [--mix hostile|memory|iccp]
"""

from __future__ import annotations

import argparse
import collections
import json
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


def png64_with(extra: bytes) -> bytes:
    """A 64x64 RGB PNG with `extra` chunks before its pixels."""
    raw = b"".join(b"\0" + bytes([90, 120, 150] * 64) for _ in range(64))
    ihdr = struct.pack(">IIBBBBB", 64, 64, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + extra + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def zeros_deflated(gib: int) -> bytes:
    """`gib` GiB of zeros, deflated (about 2 MB a GiB), made in pieces."""
    c = zlib.compressobj(9)
    piece = b"\0" * (64 << 20)
    return b"".join([c.compress(piece) for _ in range(gib * 16)] + [c.flush()])


def memory_payloads(rng: np.random.Generator, zsg: Path) -> dict[str, dict[str, tuple[str, bytes, str]]]:
    """The memory mix's cases (see the module's doc); the normal request is a rendered scene
    (`zsg synth`), so that its best box has a cloud to send as PLY."""
    side = 4088
    y, x = np.mgrid[0:side, 0:side]
    big_rgb = cv2.imencode(".png", np.stack([x % 256, y % 256, (x + y) % 256], -1).astype(np.uint8))[1].tobytes()
    # A table-top: the frame is a plane a metre away, so every box's cloud holds real points.
    big_depth = cv2.imencode(".png", (1000 + (y * 300) // side).astype(np.uint16))[1].tobytes()
    rgba16 = cv2.imencode(".png", np.stack([x * 16, y * 16, (x + y) * 8, np.full_like(x, 65535)], -1).astype(np.uint16))[1].tobytes()
    scene = Path(tempfile.mkdtemp(prefix="zsg-soak-scene-"))
    subprocess.run([str(zsg), "synth", "--out", str(scene), "--scenes", "1", "--seed", str(int(rng.integers(1 << 16)))], check=True, capture_output=True)
    rgb_path = next((scene / "rgb").glob("*.png"))
    png = rgb_path.read_bytes()
    small_depth = (scene / "depth" / rgb_path.name).read_bytes()
    # One of the scene's own phrases with a target, so that the answer has a box and a cloud.
    samples = [json.loads(line) for line in (scene / "samples.jsonl").read_text().splitlines()]
    phrase = next(s["query"] for s in samples if s.get("target_ids") or s.get("boxes"))
    q = ("", b"the red mug", "text/plain")
    k = {name: ("", str(v).encode(), "text/plain") for name, v in (("fx", side * 0.9), ("fy", side * 0.9), ("cx", side / 2), ("cy", side / 2))}
    img = lambda b: ("f.png", b, "image/png")  # noqa: E731
    near_limit = {"image": img(big_rgb), "depth": ("d.png", big_depth, "image/png"), "query": q, **k}
    return {
        "near_limit_rgb_depth_intrinsics_a": near_limit,
        "near_limit_rgb_depth_intrinsics_b": near_limit,
        "near_limit_rgba16": {"image": img(rgba16), "query": q},
        "iccp_bomb_2gib": {"image": img(png64_with(chunk(b"iCCP", b"x\0\0" + zeros_deflated(2)))), "query": q},
        "truncated_png": {"image": img(png[: len(png) // 3]), "query": q},
        "normal_as_ply": {"image": img(png), "depth": ("d.png", small_depth, "image/png"), "query": ("", phrase.encode(), "text/plain"), "?": ("", b"format=ply", "")},
    }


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


def status_kib(pid: int, field: str) -> int:
    """A /proc/PID/status field in KiB (-1 when the process is gone)."""
    try:
        return next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if line.startswith(field + ":"))
    except (OSError, StopIteration):
        return -1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30)
    ap.add_argument("--workers", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zsg", type=Path, default=ROOT / "target" / "release" / "zsg", help="the server binary")
    ap.add_argument("--mix", choices=["hostile", "memory", "iccp"], default="hostile", help="iccp: the memory mix's iCCP bomb alone, from every worker")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cases = payloads(rng) if a.mix == "hostile" else memory_payloads(rng, a.zsg)
    if a.mix == "iccp":
        cases = {"iccp_bomb_2gib": cases["iccp_bomb_2gib"]}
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
            parts = dict(cases[name])
            query_string = parts.pop("?", None)  # not a form part: the URL's query string
            code = post(url + ("?" + query_string[1].decode() if query_string else ""), parts)
            with lock:
                counts[(name, code)] += 1

    rss: list[tuple[float, int]] = []

    def sample() -> None:
        while time.time() < until and p.poll() is None:
            rss.append((time.time() - start, status_kib(p.pid, "VmRSS")))
            time.sleep(1)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(a.workers)] + [threading.Thread(target=sample)]
    start = time.time()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    died = p.poll()
    peak = status_kib(p.pid, "VmHWM") if died is None else -1
    if died is None:
        p.terminate()
        p.wait(timeout=10)
    print(f"{sum(counts.values())} requests in {(time.time() - start) / 60:.1f} min with {a.workers} workers")
    for (name, code), n in sorted(counts.items()):
        print(f"  {name:28s} {code:4d}  x{n}")
    bad = {k: n for k, n in counts.items() if k[1] >= 500 and k[1] not in (503, 504) or k[1] == -1}
    print(f"5xx other than 503/504, or no answer: {sum(bad.values())}")
    early = max((kib for t, kib in rss if t <= 30), default=-1)
    print(f"server peak RSS (VmHWM): {peak // 1024} MiB; highest sampled in the first 30 s {early // 1024} MiB, overall {max((k for _, k in rss), default=-1) // 1024} MiB")
    print(f"core files, if any: {crash_dir}")
    print("server: " + ("died with " + (f"signal {-died}" if died < 0 else f"exit {died}") if died is not None else "alive to the end"))


if __name__ == "__main__":
    main()
