"""WebSocket streaming benchmark: result rate and latency for 1 and 4 concurrent streams at 30 fps
input, with and without clouds; one stream fed faster than it is answered against sequential
`POST /ground` requests of the same JPEG frames (alternating rounds, medians); each of four streams' share; and the server's
RSS over a long stream and at the end.

With `--fleet N` it runs only a fleet: N streams at 30 fps with depth and clouds for
`--fleet-seconds`, sampling the server's RSS every second; it prints each stream's result rate,
the farthest from their mean, the slowest, and the peak RSS against the idle one (the fleet's
share per stream).

With `--baseline PATH` (another build of zsg, e.g. the commit before's) it runs only the
comparison of the two: one stream fed faster than it is answered on each server in alternating
rounds, results/s medians and their ratio.

Usage: python tools/bench_stream.py --bundle DIR [--seconds 10] [--rounds 3] [--soak 300] [--fleet 16 --fleet-seconds 300] [--baseline PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import stream_client  # noqa: E402


def serve(zsg: Path, bundle: Path) -> tuple[subprocess.Popen, str]:
    """`zsg serve` on a free port, ready: the process and its address."""
    p = subprocess.Popen([str(zsg), "serve", "--port", "0", "--model", str(bundle)], stdout=subprocess.PIPE, text=True)
    addr = p.stdout.readline().split("http://")[1].split()[0]
    while p.stdout.readline().strip() != "ready":
        pass
    return p, addr


def compare(url: str, baseline: Path, bundle: Path, data: Path, rounds: int, seconds: float, fps: float) -> None:
    """One stream fed at `fps` on this build's server and on `baseline`'s, alternating rounds."""
    q, addr = serve(baseline, bundle)
    theirs = f"ws://{addr}/ws"
    ours_rates, their_rates, ratios = [], [], []
    for _ in range(rounds):
        x = asyncio.run(streams(url, data, 1, seconds, False, depth=False, fps=fps))[0]["result_rate_hz"]
        y = asyncio.run(streams(theirs, data, 1, seconds, False, depth=False, fps=fps))[0]["result_rate_hz"]
        ours_rates.append(x)
        their_rates.append(y)
        ratios.append(x / y)
    print(
        f"one {fps:.0f} fps stream: this build {statistics.median(ours_rates):.1f} results/s, {baseline} {statistics.median(their_rates):.1f}: ratio {statistics.median(ratios):.3f} (median of {rounds} alternating rounds; each {', '.join(f'{r:.3f}' for r in ratios)})"
    )
    q.terminate()
    q.wait(timeout=10)


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


async def streams(url: str, data: Path, n: int, seconds: float, clouds: bool, depth: bool = True, fps: float = 30.0) -> list[dict]:
    def args() -> argparse.Namespace:
        return argparse.Namespace(
            url=url,
            data=data,
            query="the red mug",
            fps=fps,
            frames=int(fps * seconds),
            mode="continuous",
            query_every=30,
            encoding="jpeg",
            depth=depth,
            clouds=clouds,
            top_k=1,
            drain=1.0,
            json_out=None,
            api_key=None,
        )

    # The example's stream is the Python client's, which blocks: one thread each.
    return await asyncio.gather(*(asyncio.to_thread(stream_client.stream, args()) for _ in range(n)))


def http_rate(addr: str, frames: list[bytes], seconds: float) -> float:
    """Answers/s of back-to-back `POST /ground` requests (one kept-alive connection, the frames in
    turn, each body sent whole): what one HTTP client at concurrency 1 gets."""
    host, port = addr.rsplit(":", 1)
    c = http.client.HTTPConnection(host, int(port))
    c.connect()
    c.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    boundary = "bench-stream"
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        jpeg = frames[n % len(frames)]
        body = (
            f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="f.jpg"\r\nContent-Type: image/jpeg\r\n\r\n'.encode()
            + jpeg
            + f'\r\n--{boundary}\r\nContent-Disposition: form-data; name="query"\r\n\r\nthe red mug\r\n--{boundary}--\r\n'.encode()
        )
        c.request("POST", "/ground", body, {"Content-Type": f"multipart/form-data; boundary={boundary}"})
        r = c.getresponse()
        r.read()
        if r.status != 200:
            raise SystemExit(f"POST /ground answered {r.status}")
        n += 1
    return n / (time.perf_counter() - start)


def fleet(url: str, data: Path, pid: int, n: int, seconds: float) -> None:
    """N streams with clouds at 30 fps at once, the server's RSS sampled meanwhile."""
    idle = rss_kib(pid)
    samples: list[int] = []

    async def sample(stop: asyncio.Event) -> None:
        while not stop.is_set():
            samples.append(rss_kib(pid))
            await asyncio.sleep(1)

    async def go() -> list[dict]:
        stop = asyncio.Event()
        sampler = asyncio.create_task(sample(stop))
        res = await streams(url, data, n, seconds, True)
        stop.set()
        await sampler
        return res

    res = asyncio.run(go())
    rates = [r["result_rate_hz"] for r in res]
    mean = statistics.mean(rates)
    print(f"{n} streams at 30 fps with clouds for {seconds:.0f} s: {', '.join(f'{x:.2f}' for x in rates)} results/s each")
    print(f"mean {mean:.2f} results/s, slowest {min(rates):.2f}, the farthest from the mean {max(abs(x / mean - 1) for x in rates):.1%} off it; errors {sum(len(r['errors']) for r in res)}")
    peak = max(samples)
    print(f"server RSS idle {idle / 1024:.0f} MiB, peak {peak / 1024:.0f} MiB over the run: {(peak - idle) / 1024 / n:.1f} MiB per stream")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bundle", type=Path, default=ROOT / "models" / "zsg-lite-synth")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--soak", type=float, default=300.0)
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of one stream against HTTP at concurrency 1")
    ap.add_argument("--compare-fps", type=float, default=120.0, help="the compared stream's input rate: above what the server answers, so its result rate is the server's")
    ap.add_argument("--fleet", type=int, default=0, help="run only a fleet of this many streams with clouds")
    ap.add_argument("--fleet-seconds", type=float, default=300.0)
    ap.add_argument("--baseline", type=Path, help="another zsg binary to compare this build's stream rate with, in alternating rounds")
    a = ap.parse_args()
    zsg = ROOT / "target" / "release" / "zsg"
    data = Path(tempfile.mkdtemp()) / "frames"
    subprocess.run([str(zsg), "synth", "--out", str(data), "--scenes", "30", "--seed", "99"], check=True, capture_output=True)
    p, addr = serve(zsg, a.bundle)
    url = f"ws://{addr}/ws"
    if a.baseline:
        compare(url, a.baseline, a.bundle, data, a.rounds, a.seconds, a.compare_fps)
        p.terminate()
        p.wait(timeout=10)
        return
    if a.fleet:
        fleet(url, data, p.pid, a.fleet, a.fleet_seconds)
        p.terminate()
        p.wait(timeout=10)
        return
    # One stream against HTTP at concurrency 1, the same JPEG frames and query, no depth.
    jpegs = stream_client.load_frames(data, "jpeg", False)
    ratios, ws_rates, http_rates = [], [], []
    for _ in range(a.rounds):
        ws = asyncio.run(streams(url, data, 1, a.seconds, False, depth=False, fps=a.compare_fps))[0]["result_rate_hz"]
        web = http_rate(addr, jpegs, a.seconds)
        ws_rates.append(ws)
        http_rates.append(web)
        ratios.append(ws / web)
    print(
        f"one {a.compare_fps:.0f} fps stream {statistics.median(ws_rates):.1f} results/s, HTTP at concurrency 1 {statistics.median(http_rates):.1f} answers/s: ratio {statistics.median(ratios):.3f} (median of {a.rounds} alternating rounds)\n"
    )
    print("| streams | clouds | results/s per stream | p50 ms | p99 ms | skipped per stream |\n|---|---|---|---|---|---|")
    shares = []
    for n in (1, 4):
        for clouds in (False, True):
            res = asyncio.run(streams(url, data, n, a.seconds, clouds))
            rate = sum(r["result_rate_hz"] for r in res) / n
            p50 = sorted(r["latency_ms_p50"] for r in res)[n // 2]
            p99 = max(r["latency_ms_p99"] for r in res)
            skipped = sum(r["skipped_frames"] for r in res) / n
            print(f"| {n} | {'yes' if clouds else 'no'} | {rate:.1f} | {p50:.1f} | {p99:.1f} | {skipped:.0f} |", flush=True)
            if n > 1:
                each = [r["result_rate_hz"] for r in res]
                shares.append((clouds, each, max(abs(x / rate - 1) for x in each)))
    for clouds, each, worst in shares:
        print(f"{len(each)} streams{' with clouds' if clouds else ''}: {', '.join(f'{x:.1f}' for x in each)} results/s; the farthest from the mean is {worst:.1%} off it")
    if a.soak > 0:
        start_rss = rss_kib(p.pid)
        t = time.time()
        res = asyncio.run(streams(url, data, 1, a.soak, True))[0]
        print(f"soak: {a.soak:.0f} s stream with clouds, {res['results']} results; server RSS {start_rss / 1024:.1f} MiB at start, {rss_kib(p.pid) / 1024:.1f} MiB at end ({time.time() - t:.0f} s)")
    print(f"server RSS after the benchmark: {rss_kib(p.pid) / 1024:.1f} MiB")
    p.terminate()
    p.wait(timeout=10)


if __name__ == "__main__":
    main()
