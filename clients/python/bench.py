"""What the client adds to a call: `Client.ground` against the same request sent with raw
`requests`, in alternating rounds on one server, medians of the per-call latency.

  python clients/python/bench.py --url http://127.0.0.1:8080 --image FRAME.png [--query "the red mug"] [--rounds 5] [--calls 50]

(`rounds` × `calls` pairs, each a raw call then a client call.)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import requests

sys.path.insert(0, str(Path(__file__).resolve().parent / "src"))
from zsg_client import Client  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default="http://127.0.0.1:8080")
    ap.add_argument("--image", type=Path, required=True)
    ap.add_argument("--query", default="the red mug")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=50)
    a = ap.parse_args()
    frame = a.image.read_bytes()
    raw_session, client = requests.Session(), Client(a.url)

    def raw() -> None:
        r = raw_session.post(f"{a.url}/ground", files={"image": ("frame.png", frame)}, data={"query": a.query})
        r.raise_for_status()
        r.json()

    def ours() -> None:
        client.ground(frame, a.query)

    times: dict[str, list[float]] = {"requests": [], "zsg_client": []}
    for _ in range(2):  # warm both connections and the server
        raw(), ours()
    # Call by call, alternating, so that the server's and the machine's drift fall on both alike.
    for _ in range(a.rounds * a.calls):
        for name, call in (("requests", raw), ("zsg_client", ours)):
            t = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - t) * 1e3)
    med = {k: statistics.median(v) for k, v in times.items()}
    diffs = statistics.median(b - r for r, b in zip(times["requests"], times["zsg_client"]))
    print(f"{a.rounds * a.calls} alternating pairs: median per call requests {med['requests']:.3f} ms, zsg_client {med['zsg_client']:.3f} ms; median of the paired differences {diffs:+.3f} ms")


if __name__ == "__main__":
    main()
