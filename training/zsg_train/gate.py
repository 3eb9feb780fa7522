"""The frame gate: is a frame one of our renderer's scenes (the ZSG network's own domain) or a
photograph (the composed route's)? A logistic regression on the detector's `pooled` output (the
channel means of two of its maps), fitted on rendered frames against photographs: wallpapers and
their crops, real object cut-outs pasted onto them or onto plain surfaces, and the real-photo
validation half (never the test half). A fifth of the cut-outs (by a hash of their file) is held
out of the fitting: pasted on plain and dark surfaces, they measure how often a photograph of
objects on a plain table goes to the photograph route. The server reads the result, `gate.json` (format
zsg-gate 1), from the bundle (`src/compose/gate.rs`).
"""

from __future__ import annotations

import json
import random
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from .stamps import catalogue, load_rgba
from .stamps import default_dir as stamps_dir

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")


@dataclass
class Gate:
    """P(render) = sigmoid(bias + weights · (pooled − mean) / scale)."""

    mean: list[float]
    scale: list[float]
    weights: list[float]
    bias: float
    # A frame at or above this P(render) is answered by the ZSG network.
    min_render: float
    provenance: dict

    def probability(self, pooled: np.ndarray) -> np.ndarray:
        z = ((pooled - np.array(self.mean)) / np.array(self.scale)) @ np.array(self.weights) + self.bias
        return 1.0 / (1.0 + np.exp(-z))

    def write(self, path: Path) -> None:
        doc = {"format": "zsg-gate", "format_version": 1, **asdict(self)}
        path.write_text(json.dumps(doc, separators=(",", ":")) + "\n")


def images_in(directory: Path) -> list[Path]:
    """Every image file under `directory`, sorted."""
    return sorted(p for p in directory.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS)


def read_rgb(path: Path) -> np.ndarray | None:
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if im is None else np.ascontiguousarray(im[:, :, ::-1])


class Pooler:
    """The served detector's `pooled` output for RGB frames, resized as the server resizes them."""

    def __init__(self, detector: Path, size: int):
        self.session = ort.InferenceSession(str(detector), providers=["CPUExecutionProvider"])
        self.size = size

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        x = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_LINEAR).astype(np.float32).transpose(2, 0, 1)[None]
        return self.session.run(["pooled"], {"image": x})[0][0]


def held_out(path: str) -> bool:
    """Whether a cut-out (its file in the stamps package) is kept out of the gate's fitting."""
    return zlib.crc32(path.encode()) % 5 == 0


def _plain_surface(rng: random.Random, h: int, w: int, lo: int = 0, hi: int = 255) -> np.ndarray:
    """A table-like backdrop: one colour (each channel in lo..hi: 0..50 is a dark cloth), a
    lighting gradient, sensor noise, a little blur."""
    c = np.array([rng.randint(lo, hi) for _ in range(3)], np.float32)
    grad = np.linspace(rng.uniform(0.7, 1.0), rng.uniform(1.0, 1.3), h)[:, None, None]
    noise = np.random.default_rng(rng.randrange(1 << 30)).normal(0, rng.uniform(1, 8), (h, w, 3))
    return cv2.GaussianBlur(np.clip(c * grad * np.ones((h, w, 3)) + noise, 0, 255).astype(np.uint8), (3, 3), 0)


def stamps(held: bool) -> list[np.ndarray]:
    """The photographic cut-outs (RGBA) held out of the gate's fitting, or those fitted on."""
    return [load_rgba(stamps_dir() / c.path) for c in catalogue() if held_out(c.path) == held]


def _paste(frame: np.ndarray, cutouts: list[np.ndarray], rng: random.Random) -> np.ndarray:
    """1-4 of the cut-outs pasted onto a 640×480 frame."""
    frame = frame.astype(np.float32)
    for _ in range(rng.randint(1, 4)):
        s = cutouts[rng.randrange(len(cutouts))]
        k = rng.uniform(120, 380) / max(s.shape[:2])
        s = cv2.resize(s, (max(8, int(s.shape[1] * k)), max(8, int(s.shape[0] * k))))[:479, :639]
        h, w = s.shape[:2]
        y, x = rng.randint(0, 480 - h), rng.randint(0, 640 - w)
        a = s[:, :, 3:4] / 255.0
        frame[y : y + h, x : x + w] = frame[y : y + h, x : x + w] * (1 - a) + s[:, :, :3] * a
    return frame.astype(np.uint8)


def photographs(walls: list[Path], cutouts: int, rng: random.Random) -> list[np.ndarray]:
    """Each wallpaper, two crops of it, and `cutouts` frames of 1-4 photographic cut-outs (those
    not held out) pasted onto a wallpaper crop or a plain surface, dark ones included."""
    backs = [im for im in (read_rgb(p) for p in walls) if im is not None]
    out: list[np.ndarray] = []
    for im in backs:
        out.append(im)
        for _ in range(2):
            out.append(_crop(im, rng))
    fitted = stamps(held=False)
    for _ in range(cutouts):
        back = cv2.resize(_crop(backs[rng.randrange(len(backs))], rng), (640, 480)) if rng.random() < 0.5 else _plain_surface(rng, 480, 640)
        out.append(_paste(back, fitted, rng))
    return out


def plain_table(frames: int, dark: bool, rng: random.Random) -> list[np.ndarray]:
    """`frames` photographs of held-out cut-outs on a plain surface (a dark one: each channel
    0..50), none of them fitted on."""
    held = stamps(held=True)
    return [_paste(_plain_surface(rng, 480, 640, 0, 50) if dark else _plain_surface(rng, 480, 640), held, rng) for _ in range(frames)]


def _crop(im: np.ndarray, rng: random.Random) -> np.ndarray:
    h, w = im.shape[:2]
    s = rng.uniform(0.3, 0.7)
    ch, cw = max(8, int(h * s)), max(8, int(w * s))
    y, x = rng.randint(0, h - ch), rng.randint(0, w - cw)
    return np.ascontiguousarray(im[y : y + ch, x : x + cw])


def fit(photos: np.ndarray, renders: np.ndarray, weights: np.ndarray | None = None, l2: float = 1e-2, steps: int = 3000) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Class-balanced logistic regression, renders = 1, on standardised features; `weights` per photo
    (renders weigh 1 each before balancing). Returns mean, scale, weights, bias."""
    x = np.concatenate([photos, renders]).astype(np.float64)
    y = np.concatenate([np.zeros(len(photos)), np.ones(len(renders))])
    pw = np.ones(len(photos)) if weights is None else weights
    sw = np.concatenate([pw / pw.sum(), np.ones(len(renders)) / len(renders)]) * len(y) / 2
    mean, scale = x.mean(0), x.std(0) + 1e-6
    xn = (x - mean) / scale
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-(xn @ w + b)))
        g = (p - y) * sw
        w -= 0.1 * (xn.T @ g / len(y) + l2 * w)
        b -= 0.1 * g.mean()
    return mean, scale, w, b
