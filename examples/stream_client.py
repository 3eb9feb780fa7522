"""Stream a `zsg synth` dataset to a zsg-serve WebSocket like a robot's RGB-D camera would.

Sends frames at a fixed rate (latest frame wins on the server), prints the achieved result
rate, latency percentiles and skipped frames. Protocol: docs/websocket.md.

  python examples/stream_client.py --url ws://127.0.0.1:8080/ws --data DIR --query "the red mug" \
      --fps 30 --frames 300 [--mode continuous|on_query] [--depth] [--clouds] \
      [--encoding png|jpeg|raw|raw_bgr] [--api-key KEY]

A server started with ZSG_API_KEY needs the key: --api-key, or ZSG_API_KEY in the environment.
`raw_bgr` sends OpenCV's arrays as they are, blue first, and says so (`channel_order`).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import struct
import sys
import time
from pathlib import Path

import websockets

MAGIC, VERSION = b"ZSGF", 1
RGB_CODES = {"jpeg": 0, "png": 1, "raw": 2, "raw_bgr": 2}


def frame_message(frame_id: int, rgb: bytes, rgb_code: int, depth: bytes, depth_code: int, width: int = 0, height: int = 0) -> bytes:
    """The 36-byte little-endian header followed by the payloads."""
    header = MAGIC + struct.pack("<BBBBQQHHII", VERSION, rgb_code, depth_code, 0, frame_id, time.time_ns() // 1000, width, height, len(rgb), len(depth))
    return header + rgb + depth


def load_frames(data: Path, encoding: str, with_depth: bool) -> list[tuple[bytes, int, bytes, int, int, int]]:
    import cv2

    out = []
    for rgb_path in sorted((data / "rgb").glob("*.png")):
        depth = (data / "depth" / rgb_path.name).read_bytes() if with_depth else b""
        if encoding == "png":
            out.append((rgb_path.read_bytes(), 1, depth, 1 if with_depth else 0, 0, 0))
            continue
        img = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if encoding == "jpeg":
            out.append((cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes(), 0, depth, 1 if with_depth else 0, 0, 0))
        else:
            h, w = img.shape[:2]
            pixels = img if encoding == "raw_bgr" else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            out.append((pixels.tobytes(), 2, depth, 1 if with_depth else 0, w, h))
    if not out:
        raise SystemExit(f"no frames in {data}/rgb; make some with: zsg synth --out {data} --scenes 20")
    return out


async def stream(args: argparse.Namespace) -> dict:
    frames = load_frames(args.data, args.encoding, args.depth)
    sent_at: dict[int, float] = {}
    results: list[dict] = []
    errors: list[dict] = []
    plys = 0
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else None
    async with websockets.connect(args.url, max_size=64 * 1024 * 1024, additional_headers=headers) as ws:
        hello = json.loads(await ws.recv())
        config = {"type": "config", "query": args.query, "mode": args.mode, "clouds": args.clouds, "top_k": args.top_k}
        config["channel_order"] = "bgr" if args.encoding == "raw_bgr" else "rgb"
        await ws.send(json.dumps(config))
        done_sending = asyncio.Event()

        async def sender() -> None:
            period = 1.0 / args.fps
            start = time.perf_counter()
            for i in range(args.frames):
                rgb, rc, depth, dc, w, h = frames[i % len(frames)]
                sent_at[i] = time.perf_counter()
                await ws.send(frame_message(i, rgb, rc, depth, dc, w, h))
                if args.mode == "on_query" and i % args.query_every == args.query_every - 1:
                    await ws.send(json.dumps({"type": "query", "query": args.query}))
                await asyncio.sleep(max(0.0, start + (i + 1) * period - time.perf_counter()))
            done_sending.set()

        async def receiver() -> None:
            nonlocal plys
            while True:
                # Wake up at least every second while frames are still going out, so that the
                # last frame's wait is the drain time, not a timeout begun before it was sent.
                draining = done_sending.is_set()
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=args.drain if draining else 1.0)
                except TimeoutError:
                    if draining:
                        return
                    continue
                if isinstance(msg, bytes):
                    plys += 1
                    continue
                m = json.loads(msg)
                if m["type"] == "result":
                    m["client_latency_ms"] = (time.perf_counter() - sent_at[m["frame_id"]]) * 1000
                    m["client_received_s"] = time.perf_counter() - t0
                    results.append(m)
                elif m["type"] == "error":
                    errors.append(m)

        t0 = time.perf_counter()
        await asyncio.gather(sender(), receiver())
    # From the first frame sent to the last result received.
    elapsed = results[-1]["client_received_s"] if results else 0.0
    lat = sorted(r["client_latency_ms"] for r in results)
    pct = lambda p: lat[min(len(lat) - 1, int(round(p * (len(lat) - 1))))] if lat else float("nan")
    summary = {
        "model": hello.get("model"),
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
    ap.add_argument("--encoding", choices=sorted(RGB_CODES), default="png")
    ap.add_argument("--depth", action="store_true", help="send the depth frames too")
    ap.add_argument("--clouds", action="store_true", help="ask for the PLY after each result (needs --depth)")
    ap.add_argument("--top-k", type=int, default=1)
    ap.add_argument("--drain", type=float, default=1.5, help="seconds to wait for late results after the last frame")
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--api-key", default=os.environ.get("ZSG_API_KEY"), help="the server's ZSG_API_KEY (default: $ZSG_API_KEY)")
    args = ap.parse_args()
    try:
        s = asyncio.run(stream(args))
    except websockets.InvalidStatus as e:
        code = e.response.status_code
        if code == 401:
            said = "the key given was refused" if args.api_key else "it needs a key"
            sys.exit(f"error: {args.url} answered 401: {said}; pass the server's ZSG_API_KEY with --api-key KEY (or set ZSG_API_KEY)")
        sys.exit(f"error: {args.url} refused the stream with HTTP {code}: {e.response.body.decode(errors='replace').strip()}")
    except OSError as e:
        sys.exit(f"error: cannot reach {args.url} ({e}); is the server running? (make run)")
    print(
        f"{s['results']} results from {s['frames_sent']} frames at {s['input_fps']:g} fps: {s['result_rate_hz']:.1f} results/s, "
        f"latency p50 {s['latency_ms_p50']:.1f} ms p99 {s['latency_ms_p99']:.1f} ms, {s['skipped_frames']} frames skipped, "
        f"{s['ply_messages']} PLY messages, {len(s['errors'])} errors"
    )


if __name__ == "__main__":
    main()
