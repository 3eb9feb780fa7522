"""Stream a `zsg synth` dataset to a zsg-serve WebSocket like a robot's RGB-D camera would.

Sends frames at a fixed rate (latest frame wins on the server), prints the achieved result
rate, latency percentiles and skipped frames. The stream is the Python client's
(`clients/python`, `zsg_client.Stream`); the protocol is docs/websocket.md.

  python examples/stream_client.py --url ws://127.0.0.1:8080/ws --data DIR --query "the red mug" \
      --fps 30 --frames 300 [--mode continuous|on_query] [--depth] [--clouds] \
      [--encoding png|jpeg|raw|raw_bgr] [--api-key KEY]

A server started with ZSG_API_KEY needs the key: --api-key, or ZSG_API_KEY in the environment.
`raw_bgr` sends OpenCV's arrays as they are, blue first, and says so (`channel_order`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

try:
    import zsg_client
except ImportError:  # run from the checkout without `pip install ./clients/python`
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "clients" / "python" / "src"))
    import zsg_client
from zsg_client.stream import Frame, Stream
from zsg_client.stream import encode_frame as frame_message  # noqa: F401 (the tests' low-level framing)

ENCODINGS = ("jpeg", "png", "raw", "raw_bgr")


def load_frames(data: Path, encoding: str, with_depth: bool) -> list[Frame]:
    """Each frame of a `zsg synth` dataset as the stream sends it: encoded bytes or an array, with its depth PNG."""
    import cv2

    out: list[Frame] = []
    for rgb_path in sorted((data / "rgb").glob("*.png")):
        if encoding == "png":
            rgb = rgb_path.read_bytes()
        else:
            img = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
            if encoding == "jpeg":
                rgb = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            else:
                rgb = img if encoding == "raw_bgr" else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        out.append((rgb, (data / "depth" / rgb_path.name).read_bytes()) if with_depth else rgb)
    if not out:
        raise SystemExit(f"no frames in {data}/rgb; make some with: zsg synth --out {data} --scenes 20")
    return out


def stream(args: argparse.Namespace) -> dict:
    frames = load_frames(args.data, args.encoding, args.depth)
    sent_at: dict[int, float] = {}
    results: list[dict] = []
    errors: list[dict] = []
    plys = 0
    settings = {"query": args.query, "mode": args.mode, "clouds": args.clouds, "top_k": args.top_k, "channel_order": "bgr" if args.encoding == "raw_bgr" else "rgb"}
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else {}
    with Stream(args.url, headers, settings) as s:

        def paced():
            period = 1.0 / args.fps
            start = time.perf_counter()
            for i in range(args.frames):
                sent_at[i] = time.perf_counter()
                yield frames[i % len(frames)]
                if args.mode == "on_query" and i % args.query_every == args.query_every - 1:
                    s.ask(args.query)
                time.sleep(max(0.0, start + (i + 1) * period - time.perf_counter()))

        t0 = time.perf_counter()
        for event in s.send(paced(), drain=args.drain):
            if isinstance(event, zsg_client.Result):
                now = time.perf_counter()
                plys += event.cloud is not None
                results.append(
                    {
                        "frame_id": event.frame_id,
                        "skipped": event.skipped,
                        "latency_ms": event.latency_ms,
                        **(event.raw or {}),
                        "client_latency_ms": (now - sent_at[event.frame_id]) * 1000,
                        "client_received_s": now - t0,
                    }
                )
            elif isinstance(event, zsg_client.StreamError):
                errors.append({"error_type": event.error_type, "error": event.message, "frame_id": event.frame_id})
        model = s.model
    # From the first frame sent to the last result received.
    elapsed = results[-1]["client_received_s"] if results else 0.0
    lat = sorted(r["client_latency_ms"] for r in results)
    pct = lambda p: lat[min(len(lat) - 1, int(round(p * (len(lat) - 1))))] if lat else float("nan")
    summary = {
        "model": model,
        "frames_sent": args.frames,
        "input_fps": args.fps,
        "results": len(results),
        "result_rate_hz": len(results) / elapsed if elapsed > 0 else 0.0,
        "latency_ms_p50": pct(0.5),
        "latency_ms_p99": pct(0.99),
        "skipped_frames": sum(r["skipped"] for r in results),
        "ply_messages": plys,
        "errors": errors,
        "last_frame_id": results[-1]["frame_id"] if results else None,
    }
    if args.json_out:
        args.json_out.write_text(json.dumps({"summary": summary, "results": results}, indent=1))
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default="ws://127.0.0.1:8080/ws")
    ap.add_argument("--data", type=Path, required=True, help="a dataset directory made by zsg synth")
    ap.add_argument("--query", default="the red mug")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--mode", choices=["continuous", "on_query"], default="continuous")
    ap.add_argument("--query-every", type=int, default=30, help="on_query mode: send the query every N frames")
    ap.add_argument("--encoding", choices=ENCODINGS, default="png")
    ap.add_argument("--depth", action="store_true", help="send the depth frames too")
    ap.add_argument("--clouds", action="store_true", help="ask for the PLY after each result (needs --depth)")
    ap.add_argument("--top-k", type=int, default=1)
    ap.add_argument("--drain", type=float, default=1.5, help="seconds to wait for late results after the last frame")
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--api-key", default=os.environ.get("ZSG_API_KEY"), help="the server's ZSG_API_KEY (default: $ZSG_API_KEY)")
    args = ap.parse_args()
    try:
        s = stream(args)
    except zsg_client.errors.Unauthorized:
        said = "the key given was refused" if args.api_key else "it needs a key"
        sys.exit(f"error: {args.url} answered 401: {said}; pass the server's ZSG_API_KEY with --api-key KEY (or set ZSG_API_KEY)")
    except zsg_client.ZsgError as e:
        sys.exit(f"error: {args.url} refused the stream: {e}")
    except OSError as e:
        sys.exit(f"error: cannot reach {args.url} ({e}); is the server running? (make run)")
    print(
        f"{s['results']} results from {s['frames_sent']} frames at {s['input_fps']:g} fps: {s['result_rate_hz']:.1f} results/s, "
        f"latency p50 {s['latency_ms_p50']:.1f} ms p99 {s['latency_ms_p99']:.1f} ms, {s['skipped_frames']} frames skipped, "
        f"{s['ply_messages']} PLY messages, {len(s['errors'])} errors"
    )


if __name__ == "__main__":
    main()
