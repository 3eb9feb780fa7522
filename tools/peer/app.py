"""The service a user would write instead of zsg-serve: FastAPI + OpenCV + onnxruntime around the
same bundle, answering POST /ground with the best box. The serving-speed benchmark runs it beside
zsg-serve (`cargo bench --bench http_load` with ZSG_BENCH_PEER). Written the obvious way on
purpose: a sync endpoint (FastAPI's thread pool runs several at once), one session, no batching.

    python tools/peer/app.py --model models/zsg-lite-synth [--port 0]

Prints `peer serving on http://HOST:PORT` and then `ready`, as `zsg serve` does.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import socket
import sys
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import uvicorn
from fastapi import FastAPI, File, Form, UploadFile


def load_words(bundle: Path, m: dict) -> tuple[dict[str, int], np.ndarray]:
    w = m["words"]
    vocab = (bundle / w["vocab"]).read_text(encoding="utf-8").splitlines()
    raw = np.fromfile(bundle / w["vectors"], dtype=np.uint8)
    dim = w["dim"]
    if w["dtype"] == "i8":
        rows = raw.reshape(len(vocab), 2 + dim)
        scale = rows[:, :2].copy().view(np.float16).astype(np.float32)
        vectors = rows[:, 2:].view(np.int8).astype(np.float32) * scale
    else:
        vectors = raw.view(np.float16).astype(np.float32).reshape(len(vocab), dim)
    index: dict[str, int] = {}
    for i, word in enumerate(vocab):
        index.setdefault(word, i)
    return index, vectors


def anchors(spec: dict) -> np.ndarray:
    out = []
    for h, w in spec["feature_maps"]:
        ys = np.linspace(-1 + 1 / h, 1 - 1 / h, h) if h > 1 else np.zeros(1)
        xs = np.linspace(-1 + 1 / w, 1 - 1 / w, w) if w > 1 else np.zeros(1)
        for y in ys:
            for x in xs:
                for r in spec["ratios"]:
                    for s in spec["scales"]:
                        ah, aw = spec["anchor_scale"] * s * math.sqrt(r) * 2 / h, spec["anchor_scale"] * s / math.sqrt(r) * 2 / w
                        out.append([y, x, ah, aw])
    return np.array(out, dtype=np.float32)  # centre y, centre x, height, width


def build(bundle: Path) -> FastAPI:
    m = json.loads((bundle / "manifest.json").read_text())
    index, vectors = load_words(bundle, m)
    session = ort.InferenceSession(str(bundle / m["model"]), providers=["CPUExecutionProvider"])
    cthw = anchors(m["anchors"])
    im, cl = m["image"], m["clahe"]
    clahe = cv2.createCLAHE(clipLimit=cl["clip_limit"], tileGridSize=tuple(cl["tile_grid"])) if cl["enabled"] else None
    # Where the manifest puts CLAHE: on the frame, or on the model-sized image after the resize.
    clahe_at = cl.get("at", "frame") if clahe is not None else None
    mean, std = np.array(im["mean"], np.float32), np.array(im["std"], np.float32)
    app = FastAPI()

    def equalise(bgr: np.ndarray) -> np.ndarray:
        yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV)
        yuv[..., 0] = clahe.apply(yuv[..., 0])
        return cv2.cvtColor(yuv, cv2.COLOR_YUV2BGR)

    @app.post("/ground")
    def ground(image: UploadFile = File(...), query: str = Form(...)) -> dict:  # noqa: B008 (FastAPI's idiom)
        bgr = cv2.imdecode(np.frombuffer(image.file.read(), np.uint8), cv2.IMREAD_COLOR)
        h, w = bgr.shape[:2]
        if clahe_at == "frame":
            bgr = equalise(bgr)
        bgr = cv2.resize(bgr, (im["width"], im["height"]), interpolation=cv2.INTER_LINEAR)
        if clahe_at == "model_input":
            bgr = equalise(bgr)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        x = ((rgb.astype(np.float32) / im["scale"] - mean) / std).transpose(2, 0, 1)[None]
        tokens = re.findall(r"[^\W_]+|_", query.lower()) or ["."]
        q = np.stack([vectors[index[t]] if t in index else np.zeros(vectors.shape[1], np.float32) for t in tokens])[None]
        outs = session.run(None, {"image": x, "qvec": q, "qlens": np.array([len(tokens)], np.int64)})
        logits, reg = outs[0][0, :, 0], outs[1][0]
        i = int(np.argmax(logits))
        a, t = cthw[i], reg[i]
        cy, cx = a[0] + a[2] * t[0], a[1] + a[3] * t[1]
        bh, bw = a[2] * math.exp(min(10.0, max(-10.0, float(t[2])))), a[3] * math.exp(min(10.0, max(-10.0, float(t[3]))))
        px = lambda v, n: float(min(max((v + 1) / 2 * n, 0), n))
        box = {"x1": px(cx - bw / 2, w), "y1": px(cy - bh / 2, h), "x2": px(cx + bw / 2, w), "y2": px(cy + bh / 2, h), "score": float(1 / (1 + math.exp(-logits[i])))}
        return {"query": query, "boxes": [box], "batch_size": 1}

    return app


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--workers-threads", type=int, default=40, help="FastAPI's thread pool for sync endpoints (its default)")
    a = p.parse_args()
    sock = socket.socket()
    # uvicorn sets TCP_NODELAY on the sockets it binds itself, not on one handed to it: without
    # it, every answer on a kept-alive connection waits out the client's delayed ACK (~40 ms).
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.bind((a.host, a.port))
    print(f"peer serving on http://{a.host}:{sock.getsockname()[1]}", flush=True)
    server = uvicorn.Server(uvicorn.Config(build(a.model), log_level="warning"))
    print("ready", flush=True)
    sys.stdout.flush()
    server.run(sockets=[sock])


if __name__ == "__main__":
    main()
