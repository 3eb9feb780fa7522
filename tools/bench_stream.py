"""WebSocket streaming benchmark: result rate and latency for 1 and 4 concurrent streams at 30 fps
input, with and without clouds, and the server's RSS over a long stream.

Usage: python tools/bench_stream.py --bundle DIR [--seconds 10] [--soak 300]
"""

from __future__ import annotations

import argparse
import asyncio
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import stream_client  # noqa: E402


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


async def streams(url: str, data: Path, n: int, seconds: float, clouds: bool) -> list[dict]:
    def args() -> argparse.Namespace:
        return argparse.Namespace(
            url=url,
            data=data,
            query="the red mug",
            fps=30.0,
            frames=int(30 * seconds),
            mode="continuous",
            query_every=30,
            encoding="jpeg",
            depth=True,
            clouds=clouds,
            top_k=1,
            drain=1.0,
            json_out=None,
        )

    return await asyncio.gather(*(stream_client.stream(args()) for _ in range(n)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bundle", type=Path, default=ROOT / "models" / "zsg-lite-synth")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--soak", type=float, default=300.0)
    a = ap.parse_args()
    zsg = ROOT / "target" / "release" / "zsg"
    data = Path(tempfile.mkdtemp()) / "frames"
    subprocess.run([str(zsg), "synth", "--out", str(data), "--scenes", "30", "--seed", "99"], check=True, capture_output=True)
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(a.bundle)], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    url = f"ws://{addr}/ws"
    print("| streams | clouds | results/s per stream | p50 ms | p99 ms | skipped per stream |\n|---|---|---|---|---|---|")
    for n in (1, 4):
        for clouds in (False, True):
            res = asyncio.run(streams(url, data, n, a.seconds, clouds))
            rate = sum(r["result_rate_hz"] for r in res) / n
            p50 = sorted(r["latency_ms_p50"] for r in res)[n // 2]
            p99 = max(r["latency_ms_p99"] for r in res)
            skipped = sum(r["skipped_frames"] for r in res) / n
            print(f"| {n} | {'yes' if clouds else 'no'} | {rate:.1f} | {p50:.1f} | {p99:.1f} | {skipped:.0f} |", flush=True)
    if a.soak > 0:
        start_rss = rss_kib(p.pid)
        t = time.time()
        res = asyncio.run(streams(url, data, 1, a.soak, True))[0]
        print(f"soak: {a.soak:.0f} s stream with clouds, {res['results']} results; server RSS {start_rss / 1024:.1f} MiB at start, {rss_kib(p.pid) / 1024:.1f} MiB at end ({time.time() - t:.0f} s)")
    p.terminate()
    p.wait(timeout=10)


if __name__ == "__main__":
    main()
