"""The server's peak memory under the worst legal uploads: N at once, each a 16-bit RGBA PNG and a
16-bit depth PNG at the pixel limit (the widest decode there is), while a normal client keeps
asking. Prints the peak RSS (VmHWM) against the budget and what each request answered.

Usage: python tools/soak/memory_budget.py [--concurrent 8] [--side 4096] [--budget-mib 1024]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
from form import post

ROOT = Path(__file__).resolve().parents[2]


def status_kib(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--concurrent", type=int, default=8)
    ap.add_argument("--side", type=int, default=4096, help="frame side in pixels (the default pixel limit is 4096x4096)")
    ap.add_argument("--budget-mib", type=float, default=1024)
    ap.add_argument("--zsg", type=Path, default=ROOT / "target" / "release" / "zsg", help="the server binary")
    a = ap.parse_args()
    y, x = np.mgrid[0 : a.side, 0 : a.side]
    # Smooth content compresses well (the body limit is 32 MiB); decoding costs the same.
    rgba = np.stack([x * 16, y * 16, (x + y) * 8, np.full_like(x, 65535)], -1).astype(np.uint16)
    image = cv2.imencode(".png", rgba)[1].tobytes()
    depth = cv2.imencode(".png", ((x + y) % 4000 + 300).astype(np.uint16))[1].tobytes()
    normal = cv2.imencode(".jpg", np.full((480, 640, 3), 120, np.uint8))[1].tobytes()
    print(f"image PNG {len(image) / 2**20:.1f} MiB, depth PNG {len(depth) / 2**20:.1f} MiB ({a.side}x{a.side})")
    zsg = a.zsg
    p = subprocess.Popen([str(zsg), "serve", "--port", "0"], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    url = f"http://{addr}/ground"
    idle = status_kib(p.pid, "VmRSS")
    worst = {"image": ("f.png", image, "image/png"), "depth": ("d.png", depth, "image/png"), "query": ("", b"the mug", "text/plain")}
    small = {"image": ("f.jpg", normal, "image/jpeg"), "query": ("", b"the mug", "text/plain")}
    start = time.time()
    with concurrent.futures.ThreadPoolExecutor(a.concurrent + 1) as pool:
        heavy = [pool.submit(post, url, worst) for _ in range(a.concurrent)]
        answers = []
        while not all(f.done() for f in heavy):
            answers.append(post(url, small, timeout=30))
        codes = sorted(f.result() for f in heavy)
    peak = status_kib(p.pid, "VmHWM")
    p.terminate()
    p.wait(timeout=10)
    ok = sum(c == 200 for c in answers)
    print(
        f"{a.concurrent} worst-case uploads answered {codes} in {time.time() - start:.1f} s; a normal client got {ok} of {len(answers)} answers 200 meanwhile\n"
        f"server RSS idle {idle / 1024:.0f} MiB, peak {peak / 1024:.0f} MiB (budget {a.budget_mib:.0f} MiB): {'within' if peak / 1024 <= a.budget_mib else 'OVER'}"
    )
    if peak / 1024 > a.budget_mib or ok < len(answers):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
