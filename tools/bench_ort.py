"""Raw ONNX Runtime throughput of one or more bundles, measured in one run with interleaved
rounds (the machine is shared: compare bundles within a run, quote medians).

Usage: python tools/bench_ort.py BUNDLE [BUNDLE ...] [--batch 1] [--rounds 7] [--seconds 2]
                                 [--threads 2] [--parallel 1] [--denormals zero|keep|both]
Prints, per bundle, the median images/s and the median per-call latency at that batch size.
Session options as the server sets them: `--threads` intra-op threads, spinning off, denormals
as zero (`--denormals keep` turns that off, `both` measures each bundle both ways in the same
run). `--parallel N` runs N such sessions at once (e.g. one single-threaded session per core)
and counts their images together.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(bundle: Path, threads: int, denormals_as_zero: bool) -> tuple[ort.InferenceSession, dict]:
    m = json.loads((bundle / "manifest.json").read_text())
    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.add_session_config_entry("session.intra_op.allow_spinning", "0")
    o.add_session_config_entry("session.inter_op.allow_spinning", "0")
    o.add_session_config_entry("session.set_denormal_as_zero", "1" if denormals_as_zero else "0")
    return ort.InferenceSession(str(bundle / m["model"]), o, providers=["CPUExecutionProvider"]), m


def feeds(m: dict, batch: int, rng: np.random.Generator) -> dict:
    h, w, d = m["image"]["height"], m["image"]["width"], m["words"]["dim"]
    names = m["inputs"]
    return {
        names["image"]: rng.standard_normal((batch, 3, h, w), dtype=np.float32),
        names["qvec"]: rng.standard_normal((batch, 5, d), dtype=np.float32),
        names["qlens"]: np.full((batch,), 5, np.int64),
    }


def calls(sess: ort.InferenceSession, inputs: dict, seconds: float) -> list[float]:
    """Each call's seconds, calling for about `seconds`."""
    lat, start = [], time.perf_counter()
    while time.perf_counter() - start < seconds:
        t = time.perf_counter()
        sess.run(None, inputs)
        lat.append(time.perf_counter() - t)
    return lat


def round_once(sessions: list[ort.InferenceSession], inputs: dict, seconds: float) -> tuple[float, float]:
    """(images/s of all `sessions` together, median ms per call) over about `seconds`, the
    sessions called at once from their own threads (ONNX Runtime releases the GIL)."""
    start = time.perf_counter()
    with ThreadPoolExecutor(len(sessions)) as pool:
        lats = list(pool.map(lambda s: calls(s, inputs, seconds), sessions))
    wall = time.perf_counter() - start
    batch = next(iter(inputs.values())).shape[0]
    every = [x for lat in lats for x in lat]
    return batch * len(every) / wall, statistics.median(every) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bundles", type=Path, nargs="+")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--parallel", type=int, default=1)
    ap.add_argument("--denormals", choices=["zero", "keep", "both"], default="zero")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    runs = []
    modes = {"zero": [True], "keep": [False], "both": [True, False]}[a.denormals]
    for b in a.bundles:
        for zero in modes:
            sessions, m = zip(*(session(b, a.threads, zero) for _ in range(a.parallel)))
            inputs = feeds(m[0], a.batch, rng)
            for s in sessions:
                s.run(None, inputs)  # warm-up
            runs.append((b, zero, list(sessions), inputs, []))
    for _ in range(a.rounds):
        for _, _, sessions, inputs, results in runs:
            results.append(round_once(sessions, inputs, a.seconds))
    print(f"| bundle | denormals | sessions x threads | batch | images/s (median of {a.rounds}) | ms per call (median) |\n|---|---|---|---|---|---|")
    for b, zero, _, _, results in runs:
        print(f"| {b} | {'as zero' if zero else 'kept'} | {a.parallel} x {a.threads} | {a.batch} | {statistics.median(r[0] for r in results):.1f} | {statistics.median(r[1] for r in results):.1f} |")


if __name__ == "__main__":
    main()
