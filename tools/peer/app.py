"""The service a user would write instead of zsg-serve: FastAPI + OpenCV + onnxruntime around the
same bundle, answering POST /ground with the best boxes. The serving-speed benchmark runs it beside
zsg-serve (`cargo bench --bench http_load` with ZSG_BENCH_PEER). Written the obvious way on
purpose: a sync endpoint (FastAPI's thread pool runs several at once), no batching. With a bundle
that has the composed route (the default) it does the server's work on every frame: the detector,
the frame gate, then on a photograph the composed route (`composed.py`, the classifier for nouns
only ImageNet names) and on a render the ZSG network's best box.

    python tools/peer/app.py --model models/zsg-lite-synth [--port 0] [--workers 2 --threads 1]

`--workers N` forks N processes that accept on one socket, each with its own sessions of
`--threads` intra-op threads (0: ONNX Runtime's default) and one inference at a time: one process
a core of one thread is the usual layout of a CPU-bound ONNX service. Prints `peer serving on
http://HOST:PORT` and then `ready`, as `zsg serve` does.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import re
import signal
import socket
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import uvicorn
from fastapi import FastAPI, File, Form, UploadFile

sys.path.insert(0, str(Path(__file__).resolve().parent))
import composed  # noqa: E402 (the module beside this script)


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


def build(bundle: Path, threads: int = 0) -> FastAPI:
    if threads == 1:
        cv2.setNumThreads(1)  # one thread a worker: requests are the parallelism
    m = json.loads((bundle / "manifest.json").read_text())
    index, vectors = load_words(bundle, m)
    session = composed.session(bundle / m["model"], threads)
    cthw = anchors(m["anchors"])
    im, cl = m["image"], m["clahe"]
    clahe = cv2.createCLAHE(clipLimit=cl["clip_limit"], tileGridSize=tuple(cl["tile_grid"])) if cl["enabled"] else None
    # Where the manifest puts CLAHE: on the frame, or on the model-sized image after the resize.
    clahe_at = cl.get("at", "frame") if clahe is not None else None
    mean, std = np.array(im["mean"], np.float32), np.array(im["std"], np.float32)
    route = composed.Composed(bundle, m, index, vectors, threads) if m.get("composed") else None
    # One inference at a time in this process: FastAPI runs sync endpoints in a pool of threads,
    # and concurrent runs would only share the same cores, each holding its own tensors.
    infer = threading.Lock()
    app = FastAPI()

    def equalise(bgr: np.ndarray) -> np.ndarray:
        yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV)
        yuv[..., 0] = clahe.apply(yuv[..., 0])
        return cv2.cvtColor(yuv, cv2.COLOR_YUV2BGR)

    def network(bgr: np.ndarray, query: str) -> dict:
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
        with infer:
            outs = session.run(None, {"image": x, "qvec": q, "qlens": np.array([len(tokens)], np.int64)})
        logits, reg = outs[0][0, :, 0], outs[1][0]
        i = int(np.argmax(logits))
        a, t = cthw[i], reg[i]
        cy, cx = a[0] + a[2] * t[0], a[1] + a[3] * t[1]
        bh, bw = a[2] * math.exp(min(10.0, max(-10.0, float(t[2])))), a[3] * math.exp(min(10.0, max(-10.0, float(t[3]))))
        px = lambda v, n: float(min(max((v + 1) / 2 * n, 0), n))
        box = {"x1": px(cx - bw / 2, w), "y1": px(cy - bh / 2, h), "x2": px(cx + bw / 2, w), "y2": px(cy + bh / 2, h), "score": float(1 / (1 + math.exp(-logits[i])))}
        return {"query": query, "boxes": [box], "route": "zsg_network", "batch_size": 1}

    def photograph(rgb: np.ndarray, maps: composed.Maps, query: str, top_k: int, min_confidence: float | None) -> dict:
        phrase = composed.parse(query)
        tokens = composed.tokenize(query)
        unknown = [t for t in tokens if t not in index]
        readable = bool(tokens) and len(unknown) < len(tokens) and (not phrase.noun or phrase.noun[-1] in index or phrase.said in index)
        classified = None
        if readable and route.wants_classes(phrase):
            with infer:
                classified = route.classify(rgb, maps)
        answer = route.answer(phrase, maps, rgb, classified, top_k, min_confidence) if readable else None
        if answer is None:
            answer = {"boxes": [], "found": False, "best_confidence": 0.0, "route": "unknown_noun"}
        return {"query": query, **answer, "batch_size": 1}

    @app.post("/ground")
    def ground(image: UploadFile = File(...), query: str = Form(...), top_k: int = Form(1), min_confidence: float | None = Form(None)) -> dict:  # noqa: B008 (FastAPI's idiom)
        bgr = cv2.imdecode(np.frombuffer(image.file.read(), np.uint8), cv2.IMREAD_COLOR)
        if route is None:
            return network(bgr, query)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        with infer:
            maps = route.detect(rgb)
        if route.is_render(maps):
            return network(bgr, query)
        return photograph(rgb, maps, query, top_k, min_confidence)

    return app


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="processes accepting on the one socket")
    p.add_argument("--threads", type=int, default=0, help="ONNX Runtime intra-op threads per session (0: its default, every core)")
    a = p.parse_args()
    sock = socket.socket()
    # uvicorn sets TCP_NODELAY on the sockets it binds itself, not on one handed to it: without
    # it, every answer on a kept-alive connection waits out the client's delayed ACK (~40 ms).
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.bind((a.host, a.port))
    sock.listen(256)
    print(f"peer serving on http://{a.host}:{sock.getsockname()[1]}", flush=True)
    children = []
    for _ in range(a.workers - 1):
        pid = os.fork()
        if pid == 0:
            serve(sock, a.model, a.threads)
            os._exit(0)
        children.append(pid)
    # Each worker loads its own sessions; `ready` once this one has (the others load alike).
    server = uvicorn.Server(uvicorn.Config(build(a.model, a.threads), log_level="warning"))
    print("ready", flush=True)
    try:
        server.run(sockets=[sock])
    finally:
        for pid in children:
            os.kill(pid, signal.SIGTERM)


def serve(sock: socket.socket, model: Path, threads: int) -> None:
    """One worker process: its own sessions, serving on the shared socket; it ends with the
    first process, however that one ends (Linux's parent-death signal)."""
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    uvicorn.Server(uvicorn.Config(build(model, threads), log_level="warning")).run(sockets=[sock])


if __name__ == "__main__":
    main()
