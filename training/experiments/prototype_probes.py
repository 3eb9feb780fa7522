"""Issue 40's third attempt at nouns outside COCO: three training-free probes of the composed
route's parts on the real-photo set, each printing one line per query or pair and its totals.
Candidates are always the detector's class-agnostic peaks (any class at >= 0.03, at most 100 a
frame, one per object at IoU 0.6), decoded as the server decodes them; "top-1" means the
candidate a probe ranks first overlaps the labelled box at IoU >= 0.5.

- colour: phrases with a colour word whose noun the lexicon gives no class, candidates ranked by
  the share of their central pixels of that colour (the server's colour names), plus w x objectness
  (validation half);
- pairs: one capture, another photograph (the pairs of tools/teach_pairs.py, both halves): each
  candidate compared with the taught box by DINOv2 descriptors: the mean token of the box's centre
  on the frame squeezed to 224 (the server's), on the frame in 2 x 2 tiles (448 px in all), and the
  box's own crop through the trunk (mean patch token; class token);
- bank: prototypes of the Tux Paint cut-outs (each pasted on 3 wallpaper crops, the mask-weighted
  mean token) naming the candidates, for nouns within three WordNet steps of a cut-out's name:
  the noun's similarity, its margin over its WordNet family, its z-score over every name, with
  and without objectness, and objectness alone (validation half).

    $(make -s train-python) training/experiments/prototype_probes.py colour|pairs|bank
"""

from __future__ import annotations

import itertools
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "training"), str(ROOT / "tools")]

from real_photo_sheet import iou  # noqa: E402
from teach_pairs import samples  # noqa: E402
from zsg_train.bank import MEAN, STD, _paste  # noqa: E402
from zsg_train.detector import decode  # noqa: E402
from zsg_train.stamps import catalogue, default_dir, load_rgba  # noqa: E402
from zsg_train.wordnet import WordNet  # noqa: E402

BUNDLE = ROOT / "models" / "zsg-lite-synth"
REAL = ROOT / "tests" / "data" / "real_photos"
COLOURS = ("red", "orange", "yellow", "green", "blue", "purple", "pink", "brown", "black", "white", "gray", "grey", "silver")
Box = list[float]


def unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-9)


class Parts:
    """The bundle's detector and trunk, and each frame's outputs once."""

    def __init__(self) -> None:
        self.detector = ort.InferenceSession(str(BUNDLE / "detector.onnx"), providers=["CPUExecutionProvider"])
        self.trunk = ort.InferenceSession(str(BUNDLE / "trunk.onnx"), providers=["CPUExecutionProvider"])
        self.mean = np.array(json.loads((BUNDLE / "bank.json").read_text())["mean_token"], np.float32)
        self.size = json.loads((BUNDLE / "manifest.json").read_text())["composed"]["detector_size"]
        self.frames: dict[Path, np.ndarray] = {}

    def rgb(self, path: Path) -> np.ndarray:
        if path not in self.frames:
            self.frames[path] = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        return self.frames[path]

    def candidates(self, img: np.ndarray) -> list[tuple[float, Box]]:
        """The class-agnostic peaks as (best class score, box in frame pixels), strongest first."""
        s = self.size
        x = cv2.resize(img, (s, s), interpolation=cv2.INTER_LINEAR).astype(np.float32).transpose(2, 0, 1)[None]
        heat, sides = (o[0] for o in self.detector.run(["heat", "sides"], {"image": x}))
        h, w = img.shape[:2]
        found = [
            (score, [np.clip(b[0] / s, 0, 1) * w, np.clip(b[1] / s, 0, 1) * h, np.clip(b[2] / s, 0, 1) * w, np.clip(b[3] / s, 0, 1) * h])
            for score, _, b, _ in decode(heat, sides, list(range(heat.shape[0])), min_score=0.03, top=heat[0].size)
        ]
        kept: list[tuple[float, Box]] = []
        for p in found:
            if p[1][2] - p[1][0] >= 1 and p[1][3] - p[1][1] >= 1 and all(iou(p[1], k[1]) <= 0.6 for k in kept):
                kept.append(p)
        return kept[:100]

    def tokens(self, images: list[np.ndarray]) -> np.ndarray:
        """The trunk's tokens (class token first) of each image squeezed to 224, unit length."""
        x = np.stack([((cv2.resize(i, (224, 224), interpolation=cv2.INTER_AREA).astype(np.float32) / 255 - MEAN) / STD).transpose(2, 0, 1) for i in images])
        return unit(self.trunk.run(["tokens"], {"input_image": x})[0])

    def grid(self, img: np.ndarray, tiles: int) -> np.ndarray:
        """The frame's patch tokens as a (16 tiles)² grid, mean-removed and unit, as the server's bank compares them."""
        h, w = img.shape[:2]
        crops = [img[r * h // tiles : (r + 1) * h // tiles, c * w // tiles : (c + 1) * w // tiles] for r in range(tiles) for c in range(tiles)]
        t = self.tokens(crops)[:, 1:].reshape(tiles, tiles, 16, 16, -1).transpose(0, 2, 1, 3, 4).reshape(16 * tiles, 16 * tiles, -1)
        return unit(t - self.mean)


def centre(grid: np.ndarray, b: Box, w: int, h: int) -> np.ndarray:
    """The mean token over the central half (each way) of a box."""
    n = grid.shape[0]
    cx, cy, hw, hh = (b[0] + b[2]) / 2 / w, (b[1] + b[3]) / 2 / h, (b[2] - b[0]) / 4 / w, (b[3] - b[1]) / 4 / h
    c0, r0 = max(int(np.floor((cx - hw) * n)), 0), max(int(np.floor((cy - hh) * n)), 0)
    c1, r1 = min(max(int(np.ceil((cx + hw) * n)), c0 + 1), n), min(max(int(np.ceil((cy + hh) * n)), r0 + 1), n)
    return unit(grid[r0:r1, c0:c1].reshape(-1, grid.shape[-1]).mean(0))


def colour_share(img: np.ndarray, b: Box, colour: str) -> float:
    """The share of the box's central pixels the server names `colour` (src/compose/colour.rs)."""
    h, w = img.shape[:2]
    cx, cy, hw, hh = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 4, (b[3] - b[1]) / 4
    xs = (np.clip(cx - hw, 0, w - 1) + (np.clip(cx + hw, 0, w - 1) - np.clip(cx - hw, 0, w - 1)) * (np.arange(32) + 0.5) / 32).astype(int)
    ys = (np.clip(cy - hh, 0, h - 1) + (np.clip(cy + hh, 0, h - 1) - np.clip(cy - hh, 0, h - 1)) * (np.arange(32) + 0.5) / 32).astype(int)
    p = img[ys][:, xs].astype(np.float32) / 255
    r, g, bl = p[..., 0], p[..., 1], p[..., 2]
    mx, mn = p.max(-1), p.min(-1)
    s = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0)
    d = np.maximum(mx - mn, 1e-9)
    hue = np.where(mx == r, 60 * np.mod((g - bl) / d, 6), np.where(mx == g, 60 * ((bl - r) / d + 2), 60 * ((r - g) / d + 4)))
    chroma = np.select(
        [(hue < 12) | (hue >= 340), hue < 42, hue < 70, hue < 165, hue < 255, hue < 290],
        [np.where((s < 0.5) & (mx > 0.75), "pink", np.where(mx < 0.45, "brown", "red")), np.where(mx < 0.6, "brown", "orange"), np.where(mx < 0.45, "brown", "yellow"), "green", "blue", "purple"],
        "pink",
    )
    names = np.where(mx < 0.2, "black", np.where(s < 0.2, np.where(mx > 0.72, "white", np.where(mx < 0.3, "black", "gray")), chroma))
    return float((names == {"grey": "gray", "silver": "gray"}.get(colour, colour)).mean())


PLACE = re.compile(r"\b(on|in|at|to|next|left|right|top|bottom|middle)\b.*$")


def head_noun(query: str, wn: WordNet) -> str | None:
    """The query's noun without article, colours and place words: the longest ending WordNet knows."""
    words = [w for w in PLACE.sub("", query.lower()).split() if w not in ("the", "a", "an", "big", "small", "bald") and w not in COLOURS]
    if not words:
        return None
    for n in (" ".join(words), words[-1], " ".join(words).rstrip("s"), words[-1].rstrip("s")):
        if wn.offsets(n):
            return n
    return words[-1]


def classed(noun: str, lexicon: dict) -> bool:
    """Whether the lexicon gives the noun a detector class by name or as a kind of it."""
    maps = lexicon["nouns"].get(noun)
    return maps is not None and maps[0][1] in (0, 1)


def queries(half: str) -> list[dict]:
    return [json.loads(line) for line in (REAL / half / "samples.jsonl").read_text().splitlines()]


def tally(totals: dict[str, list[int]], name: str, right: bool) -> None:
    t = totals.setdefault(name, [0, 0])
    t[0] += right
    t[1] += 1


def colour_probe(parts: Parts) -> None:
    wn, lexicon, totals = WordNet(), json.loads((BUNDLE / "lexicon.json").read_text()), {}
    for q in queries("val"):
        colours = [w for w in q["query"].split() if w in COLOURS]
        noun = head_noun(q["query"], wn)
        if not colours or not noun or classed(noun, lexicon) or not q["boxes"]:
            continue
        img = parts.rgb(REAL / "val" / q["image"])
        cands = parts.candidates(img)
        share = [np.mean([colour_share(img, b, c) for c in colours]) for _, b in cands]
        for w in (0.0, 0.5, 1.0, 2.0):
            best = max(range(len(cands)), key=lambda i: share[i] + w * cands[i][0])
            tally(totals, f"colour + {w} x objectness", iou(cands[best][1], q["boxes"][0]) >= 0.5)
        print(f"{q['query']:28} candidates {len(cands):3d}, one on the object: {any(iou(b, q['boxes'][0]) >= 0.5 for _, b in cands)}")
    report(totals)


def pairs_probe(parts: Parts) -> None:
    totals: dict[str, list[int]] = {}
    for noun, group in sorted(samples().items()):
        for (dir_a, taught), (dir_b, asked) in itertools.permutations(group, 2):
            if (dir_a, taught["image"]) == (dir_b, asked["image"]):
                continue
            ia, ib = parts.rgb(dir_a / taught["image"]), parts.rgb(dir_b / asked["image"])
            (ha, wa), (hb, wb) = ia.shape[:2], ib.shape[:2]
            cands = parts.candidates(ib)
            boxes, objectness = [b for _, b in cands], np.array([s for s, _ in cands])
            on = np.array([iou(b, asked["boxes"][0]) >= 0.5 for b in boxes])
            sims: dict[str, np.ndarray] = {"objectness alone": objectness}
            for tiles in (1, 2):
                ga, gb = parts.grid(ia, tiles), parts.grid(ib, tiles)
                taught_d = centre(ga, taught["boxes"][0], wa, ha)
                sims[f"box centre, {224 * tiles} px"] = np.array([centre(gb, b, wb, hb) @ taught_d for b in boxes])
            ta, tb = parts.tokens([crop(ia, taught["boxes"][0])]), np.concatenate([parts.tokens([crop(ib, b) for b in boxes[i : i + 16]]) for i in range(0, len(boxes), 16)])
            sims["crop, class token"] = tb[:, 0] @ ta[0, 0]
            sims["crop, mean patch token"] = unit(tb[:, 1:].mean(1)) @ unit(ta[0, 1:].mean(0))
            for name, s in sims.items():
                tally(totals, name, bool(on[int(np.argmax(s))]))
            print(f"{noun:10} {taught['id']:22} -> {asked['id']:22} a candidate on it: {on.any()}")
    report(totals)


def crop(img: np.ndarray, b: Box, pad: float = 0.1) -> np.ndarray:
    h, w = img.shape[:2]
    bw, bh = b[2] - b[0], b[3] - b[1]
    x0, y0 = int(max(0, b[0] - pad * bw)), int(max(0, b[1] - pad * bh))
    return img[y0 : max(int(min(h, b[3] + pad * bh)), y0 + 2), x0 : max(int(min(w, b[2] + pad * bw)), x0 + 2)]


def prototypes(parts: Parts, wn: WordNet) -> tuple[list[str], np.ndarray]:
    """One prototype per cut-out name: the mask-weighted mean token of its cut-outs, each pasted on three wallpaper crops."""
    from zsg_train.composite import COMMON_WORDS
    from zsg_train.words import _glove

    glove = _glove()[0]
    walls = sorted((Path.home() / ".cache" / "zsg-serve" / "wallpapers").rglob("*.jpg"))[:40]
    backs = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in walls]
    rng = np.random.default_rng(0)
    per: dict[str, list[np.ndarray]] = {}
    for c in catalogue(default_dir(), wn, set(glove), set(glove[:COMMON_WORDS])):
        rgba = load_rgba(default_dir() / c.path)
        for _ in range(3):
            b = backs[int(rng.integers(len(backs)))]
            s = int(min(b.shape[:2]) * rng.uniform(0.4, 1.0))
            y, x = int(rng.integers(0, b.shape[0] - s + 1)), int(rng.integers(0, b.shape[1] - s + 1))
            canvas, mask = _paste(cv2.resize(b[y : y + s, x : x + s], (224, 224), interpolation=cv2.INTER_AREA), rgba, 224, rng)
            t = unit(parts.tokens([canvas])[0, 1:] - parts.mean)
            cover = cv2.resize(mask, (16, 16), interpolation=cv2.INTER_AREA).reshape(-1)
            weight = cover * (cover >= 0.5) if (cover >= 0.5).any() else (cover == cover.max()).astype(np.float32)
            per.setdefault(c.name, []).append(unit((t * weight[:, None]).sum(0)))
    names = sorted(per)
    return names, np.stack([unit(np.mean(per[n], 0)) for n in names])


def family_depth(wn: WordNet) -> Callable[[str, str], int]:
    """Steps from a noun's first sense up to the nearest ancestor it shares with another word's (99: none)."""
    memo: dict[str, dict[int, int]] = {}

    def ancestors(word: str) -> dict[int, int]:
        if word not in memo:
            out: dict[int, int] = {}
            level, depth = wn.offsets(word)[:1], 0
            while level and depth < 14:
                nxt: list[int] = []
                for o in level:
                    if o not in out:
                        out[o] = depth
                        nxt += list(wn.synset(o).hypernyms)
                level, depth = nxt, depth + 1
            memo[word] = out
        return memo[word]

    def depth(a: str, b: str) -> int:
        if a == b:
            return 0
        x, y = ancestors(a), ancestors(b)
        return min((max(x[o], y[o]) for o in x if o in y), default=99)

    return depth


def bank_probe(parts: Parts) -> None:
    wn, lexicon, totals = WordNet(), json.loads((BUNDLE / "lexicon.json").read_text()), {}
    names, protos = prototypes(parts, wn)
    depth = family_depth(wn)
    for q in queries("val"):
        noun = head_noun(q["query"], wn)
        if not noun or classed(noun, lexicon) or not q["boxes"]:
            continue
        d = np.array([depth(noun, n) for n in names])
        if d.min() > 3:
            continue
        own, family = np.flatnonzero(d == d.min()), np.flatnonzero((d > d.min()) & (d <= d.min() + 3))
        img = parts.rgb(REAL / "val" / q["image"])
        h, w = img.shape[:2]
        cands = parts.candidates(img)
        grid = parts.grid(img, 1)
        sim = np.stack([centre(grid, b, w, h) for _, b in cands]) @ protos.T
        objectness = np.array([s for s, _ in cands])
        mine = sim[:, own].max(1)
        z = (mine - sim.mean(1)) / (sim.std(1) + 1e-6)
        on = np.array([iou(b, q["boxes"][0]) >= 0.5 for _, b in cands])
        scores = {
            "noun's similarity": mine,
            "margin over its WordNet family": mine - (sim[:, family].max(1) if family.size else 0.0),
            "z-score over every name": z,
            "similarity + objectness": mine + objectness,
            "z-score + 5 x objectness": z + 5 * objectness,
            "objectness alone": objectness,
        }
        for name, s in scores.items():
            tally(totals, name, bool(on[int(np.argmax(s))]))
        rank = (sim > mine[:, None]).sum(1)
        print(
            f"{q['query']:26} nearest names {[names[i] for i in own][:3]} (depth {d.min()}); a candidate on it: {on.any()}; the noun's rank there among {len(names)} names: {rank[on].min() if on.any() else '-'}"
        )
    report(totals)


def report(totals: dict[str, list[int]]) -> None:
    for name, (right, n) in sorted(totals.items(), key=lambda kv: -kv[1][0]):
        print(f"top-1 on the object, {name}: {right} of {n}")


if __name__ == "__main__":
    probes = {"colour": colour_probe, "pairs": pairs_probe, "bank": bank_probe}
    if len(sys.argv) != 2 or sys.argv[1] not in probes:
        raise SystemExit(f"usage: prototype_probes.py {'|'.join(probes)}")
    probes[sys.argv[1]](Parts())
