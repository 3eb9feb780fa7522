"""The composed route for photographs as a Python user would write it beside the same bundle: the
phrase read into its noun, colours, place, landmark and plurality; the noun through the bundle's
lexicon onto the detector's COCO classes (or its nearest class name by word vector), or onto
ImageNet's classes for the frame's strongest boxes named by the bundle's classifier; each
candidate's confidence the manifest's logistic rule of its features; the words that select
(place, landmark side, colour) choosing before the threshold. A port of zsg-serve's
src/preprocess/phrase.rs, src/compose/{lexicon,colour,mod}.rs and src/model/detector.rs, kept to
what a photograph needs (no taught nouns: the bench teaches nothing), so that the serving
benchmark compares the same work (`tools/peer/app.py` serves it).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

# ---- the phrase ----

COLOURS = {
    "red": "red",
    "orange": "orange",
    "yellow": "yellow",
    "gold": "yellow",
    "golden": "yellow",
    "green": "green",
    "blue": "blue",
    "purple": "purple",
    "violet": "purple",
    "pink": "pink",
    "brown": "brown",
    "beige": "brown",
    "tan": "brown",
    "black": "black",
    "white": "white",
    "gray": "gray",
    "grey": "gray",
    "silver": "gray",
}
FILLERS = set("the a an this that please find show me point get grab pick give where is are one object thing which its side corner part most very".split())
EVERY = set("all every each both these those".split())
PLURALIA = set("scissors eyeglasses spectacles sunglasses pants trousers jeans shorts binoculars headphones tongs pliers tweezers goggles clothes".split())
IRREGULAR = dict(
    people="person",
    men="man",
    women="woman",
    children="child",
    mice="mouse",
    feet="foot",
    teeth="tooth",
    geese="goose",
    knives="knife",
    leaves="leaf",
    shelves="shelf",
    loaves="loaf",
    wolves="wolf",
    halves="half",
)
PLACES: dict[str, tuple[str, int]] = {}
for _words, _place in [
    ("left leftmost first", ("left", 0)),
    ("right rightmost last", ("right", 0)),
    ("top topmost upper uppermost highest", ("top", 0)),
    ("bottom bottommost lower lowest lowermost", ("bottom", 0)),
    ("middle center centre central centermost centremost", ("middle", 0)),
    ("big bigger biggest large larger largest huge tall taller tallest", ("largest", 0)),
    ("small smaller smallest little tiny short shorter shortest", ("smallest", 0)),
    ("nearest closest near front", ("nearest", 0)),
    ("farthest furthest far back", ("farthest", 0)),
    ("second", ("left", 1)),
    ("third", ("left", 2)),
]:
    for _w in _words.split():
        PLACES[_w] = _place


@dataclass
class Phrase:
    """A phrase as the server reads it."""

    noun: list[str] = field(default_factory=list)
    said: str = ""
    colours: list[str] = field(default_factory=list)
    place: tuple[str, int] | None = None
    plural: bool = False
    landmark: tuple[str, Phrase] | None = None


def tokenize(text: str) -> list[str]:
    return re.findall(r"[^\W_]+", text.lower())


def singular(w: str) -> str:
    if w in IRREGULAR:
        return IRREGULAR[w]
    if w in PLURALIA or len(w) < 4 or w.endswith(("ss", "us", "is")):
        return w
    if w.endswith("ies"):
        return w[:-3] + "y"
    for end in ("ses", "xes", "zes", "ches", "shes", "oes"):
        if w.endswith(end):
            return w[: -len(end)] + end[:-2]
    return w[:-1] if w.endswith("s") else w


def relation_at(t: list[str], i: int) -> tuple[str, int] | None:
    at = lambda k: t[i + k] if i + k < len(t) else ""
    side = {"left": "left_of", "right": "right_of"}
    if at(0) in side and at(1) == "of":
        return side[at(0)], 2
    if at(0) in ("to", "on", "at") and at(1) in side and at(2) == "of":
        return side[at(1)], 3
    if (at(0), at(1), at(2)) == ("in", "front", "of"):
        return "in_front_of", 3
    if (at(0), at(1), at(2)) == ("on", "top", "of"):
        return "above", 3
    if (at(0), at(1)) in (("next", "to"), ("close", "to")):
        return "next_to", 2
    for words, rel in (("behind", "behind"), ("beside near by besides alongside", "next_to"), ("on above over atop onto", "above"), ("under below beneath underneath", "below")):
        if at(0) in words.split():
            return rel, 1
    return None


def parse(text: str) -> Phrase:
    return parse_words([w for w in tokenize(text) if w not in FILLERS])


def parse_words(t: list[str]) -> Phrase:
    p = Phrase()
    rest: list[str] = []
    i = 0
    while i < len(t):
        w = t[i]
        if w in ("on", "at", "in", "to") and i + 1 < len(t) and t[i + 1] in PLACES and (t[i + 2] if i + 2 < len(t) else None) != "of":
            p.place = PLACES[t[i + 1]]
            i += 2
            continue
        rel = relation_at(t, i) if rest else None
        if rel:
            landmark = parse_words(t[i + rel[1] :])
            if landmark.noun:
                p.landmark = (rel[0], landmark)
            break
        if w in ("in", "with", "wearing", "holding", "having") and rest:
            p.colours += [COLOURS[x] for x in t[i + 1 :] if x in COLOURS]
            break
        if w in EVERY:
            p.plural = True
        elif w in PLACES:
            p.place = (PLACES[w][0], p.place[1]) if p.place and p.place[1] > 0 else PLACES[w]
        elif w not in ("of", "and", "to", "on", "at", "in", "from"):
            rest.append(w)
        i += 1
    noun = []
    for k, w in enumerate(rest):
        if w in COLOURS and k + 1 < len(rest):
            p.colours.append(COLOURS[w])
        else:
            noun.append(w)
    if noun:
        s = singular(noun[-1])
        p.plural |= s != noun[-1]
        p.said = noun[-1]
        p.noun = noun[:-1] + [s]
    return p


# ---- colour words on pixels ----

_CODES = ["red", "orange", "yellow", "green", "blue", "purple", "pink", "brown", "black", "white", "gray"]
_GRID = (np.arange(32, dtype=np.float32) + 0.5) / 32


def colour_names(px: np.ndarray) -> np.ndarray:
    """Each RGB8 pixel's colour name (an index of _CODES), by hue, saturation and value."""
    rgb = px.reshape(-1, 3).astype(np.float32) / np.float32(255)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    v = np.maximum(np.maximum(r, g), b)
    d = v - np.minimum(np.minimum(r, g), b)
    s = np.where(v > 0, d / np.where(v > 0, v, 1), 0)
    dd = np.where(d > 0, d, 1)
    hr = np.mod((g - b) / dd, 6)
    h = np.float32(60) * np.where(v == r, hr, np.where(v == g, (b - r) / dd + 2, (r - g) / dd + 4))
    out = np.select(
        [
            (h < 12) | (h >= 340),
            h < 42,
            h < 70,
            h < 165,
            h < 255,
            h < 290,
        ],
        [
            np.where((s < 0.5) & (v > 0.75), 6, np.where(v < 0.45, 7, 0)),
            np.where(v < 0.6, 7, 1),
            np.where(v < 0.45, 7, 2),
            3,
            4,
            5,
        ],
        6,
    )
    out = np.where(s < 0.2, np.where(v > 0.72, 9, np.where(v < 0.3, 8, 10)), out)
    return np.where(v < 0.2, 8, out).reshape(px.shape[:-1])


def colour_share(rgb: np.ndarray, xyxy: list[float], colours: list[str]) -> float:
    """The mean over `colours` of the share of 32×32 samples of the box's central half named so."""
    h, w = rgb.shape[:2]
    cx, cy = (xyxy[0] + xyxy[2]) / 2, (xyxy[1] + xyxy[3]) / 2
    hw, hh = (xyxy[2] - xyxy[0]) / 4, (xyxy[3] - xyxy[1]) / 4
    x0, x1 = min(max(cx - hw, 0), w - 1), min(max(cx + hw, 0), w - 1)
    y0, y1 = min(max(cy - hh, 0), h - 1), min(max(cy + hh, 0), h - 1)
    xs = (x0 + (x1 - x0) * _GRID).astype(np.int64)
    ys = (y0 + (y1 - y0) * _GRID).astype(np.int64)
    names = colour_names(rgb[ys[:, None], xs[None, :]])
    return float(np.mean([(names == _CODES.index(c)).mean() for c in colours]))


# ---- boxes ----


def iou(a: list[float], b: list[float]) -> float:
    iw = max(min(a[2], b[2]) - max(a[0], b[0]), 0.0)
    ih = max(min(a[3], b[3]) - max(a[1], b[1]), 0.0)
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def holds(rel: str, a: list[float], b: list[float]) -> bool:
    ax, ay, bx, by = (a[0] + a[2]) / 2, (a[1] + a[3]) / 2, (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    size = (max(b[2] - b[0], b[3] - b[1]) + max(a[2] - a[0], a[3] - a[1])) / 2
    return {
        "left_of": ax < bx,
        "right_of": ax > bx,
        "above": ay < by,
        "below": ay > by,
        "next_to": math.hypot(ax - bx, ay - by) < 2.5 * size,
        "in_front_of": a[3] > b[3],
        "behind": a[3] < b[3],
    }[rel]


@dataclass
class Maps:
    """The detector's outputs for one frame: class heat [C, R, W], box sides [4, R, W], pooled."""

    heat: np.ndarray
    sides: np.ndarray
    pooled: np.ndarray

    def peaks(self, classes: list[int], min_score: float, top: int) -> list[tuple[int, int, float, int]]:
        """(row, col, score, class) of the local maxima of the best of `classes`, strongest first."""
        classes = [c for c in classes if c < self.heat.shape[0]]
        if not classes:
            return []
        sub = self.heat[classes]
        best, arg = sub.max(0), sub.argmax(0)
        pad = np.pad(best, 1, constant_values=-np.inf)
        rows, cols = best.shape
        around = np.max([pad[dy : dy + rows, dx : dx + cols] for dy in range(3) for dx in range(3)], 0)
        r, c = np.nonzero((best >= min_score) & (best >= around))
        score = best[r, c]
        order = np.argsort(-score, kind="stable")[:top]
        return [(int(r[k]), int(c[k]), float(score[k]), classes[int(arg[r[k], c[k]])]) for k in order]

    def box_at(self, row: int, col: int) -> list[float]:
        """The cell's box in [0, 1] of the detector's square."""
        _, rows, cols = self.sides.shape
        left, top, right, bottom = (self.sides[:, row, col] * 16.0).tolist()
        cx, cy, w, h = (col + 0.5) * 4, (row + 0.5) * 4, cols * 4, rows * 4
        clip = lambda x: min(max(x, 0.0), 1.0)
        return [clip((cx - left) / w), clip((cy - top) / h), clip((cx + right) / w), clip((cy + bottom) / h)]

    def rival(self, row: int, col: int, classes: list[int]) -> float:
        others = np.ones(self.heat.shape[0], bool)
        others[classes] = False
        return float(self.heat[others, row, col].max()) if others.any() else 0.0


# ---- the bundle's parts ----

FEATURES = [
    "score",
    "margin",
    "kind_name",
    "kind_kind_of",
    "kind_group",
    "kind_sibling",
    "kind_nearest",
    "similarity",
    "colour",
    "colour_asked",
    "relation",
    "relation_asked",
    "imagenet",
    "imagenet_prob",
    "imagenet_margin",
    "imagenet_objectness",
    "imagenet_level",
]


def session(path: Path, threads: int) -> ort.InferenceSession:
    o = ort.SessionOptions()
    if threads > 0:
        o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])


@dataclass
class Resolved:
    noun: str
    classes: list[int]
    kind: str
    similarity: list[float]


@dataclass
class Candidate:
    xyxy: list[float]
    score: float
    strength: float
    features: dict[str, float]
    classified: int | None
    confidence: float
    rank: float


def endings(noun: list[str], said: str) -> list[str]:
    out = []
    for s in range(len(noun)):
        part = noun[s:]
        out.append(" ".join(part))
        if len(part) > 1:
            out.append("".join(part))
    if noun and said and said != noun[-1]:
        out += [said, said.rstrip("s")]
    return out


class Composed:
    """The composed route of a bundle, with its detector, gate and classifier sessions."""

    def __init__(self, bundle: Path, manifest: dict, index: dict[str, int], vectors: np.ndarray, threads: int) -> None:
        c = manifest["composed"]
        self.index, self.vectors = index, vectors
        self.rule = c["confidence"]
        self.size = int(c["detector_size"])
        self.detector = session(bundle / c["detector"], threads)
        lexicon = json.loads((bundle / c["lexicon"]).read_text())
        self.classes: list[str] = lexicon["classes"]
        kinds = lexicon["kinds"]
        self.nouns = {n: ([m[0] for m in maps], kinds[maps[0][1]]) for n, maps in lexicon["nouns"].items() if maps}
        imagenet = lexicon.get("imagenet") or {"classes": [], "nouns": {}}
        self.imagenet_nouns: dict[str, tuple[int, list[int]]] = {n: (v[0], v[1]) for n, v in imagenet["nouns"].items()}
        vecs = [self.phrase_vector(name) for name in self.classes]
        self.class_ids = [k for k, v in enumerate(vecs) if v is not None]
        self.class_vectors = np.stack([v for v in vecs if v is not None])
        g = json.loads((bundle / c["gate"]).read_text()) if c.get("gate") else None
        self.gate = g and (np.array(g["mean"], np.float32), np.array(g["scale"], np.float32), np.array(g["weights"], np.float32), float(g["bias"]), float(g["min_render"]))
        cl = c.get("classifier")
        self.classifier = session(bundle / cl["file"], threads) if cl else None
        self.crop_size, self.crop_boxes = (int(cl["size"]), int(cl["boxes"])) if cl else (0, 0)

    def vector(self, w: str) -> np.ndarray | None:
        i = self.index.get(w)
        return None if i is None else self.vectors[i]

    def phrase_vector(self, text: str) -> np.ndarray | None:
        vs = [self.vector(w) for w in text.split(" ")]
        if any(v is None for v in vs):
            return None
        s = np.sum(vs, 0)
        n = float(np.sqrt((s * s).sum()))
        return s / n if n > 0 else None

    # -- the frame --

    def detect(self, rgb: np.ndarray) -> Maps:
        x = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_LINEAR).transpose(2, 0, 1)[None].astype(np.float32)
        heat, sides, pooled = self.detector.run(["heat", "sides", "pooled"], {"image": x})
        return Maps(heat[0], sides[0], pooled[0])

    def is_render(self, maps: Maps) -> bool:
        if not self.gate:
            return False
        mean, scale, weights, bias, min_render = self.gate
        z = bias + float((((maps.pooled - mean) / scale) * weights).sum())
        return 1 / (1 + math.exp(-z)) >= min_render

    def classify(self, rgb: np.ndarray, maps: Maps) -> tuple[list[list[float]], list[float], np.ndarray]:
        """The frame's strongest boxes of any class (pixels), their scores and ImageNet probabilities."""
        h, w = rgb.shape[:2]
        boxes: list[list[float]] = []
        scores: list[float] = []
        for row, col, score, _ in maps.peaks(list(range(maps.heat.shape[0])), 0.03, 100):
            if len(boxes) == self.crop_boxes:
                break
            b = maps.box_at(row, col)
            xyxy = [b[0] * w, b[1] * h, b[2] * w, b[3] * h]
            if xyxy[2] - xyxy[0] >= 2 and xyxy[3] - xyxy[1] >= 2 and all(iou(o, xyxy) <= 0.6 for o in boxes):
                boxes.append(xyxy)
                scores.append(score)
        if not boxes or self.classifier is None:
            return boxes, scores, np.zeros((0, 0), np.float32)
        crops = []
        for b in boxes:
            mx, my = 0.1 * (b[2] - b[0]), 0.1 * (b[3] - b[1])
            x1 = min(max(math.floor(b[0] - mx), 0), w - 1)
            y1 = min(max(math.floor(b[1] - my), 0), h - 1)
            x2 = min(max(math.ceil(b[2] + mx), x1 + 1), w)
            y2 = min(max(math.ceil(b[3] + my), y1 + 1), h)
            crops.append(cv2.resize(rgb[y1:y2, x1:x2], (self.crop_size, self.crop_size), interpolation=cv2.INTER_LINEAR).transpose(2, 0, 1))
        (logits,) = self.classifier.run(["logits"], {"image": np.stack(crops).astype(np.float32)})
        e = np.exp(logits - logits.max(1, keepdims=True))
        return boxes, scores, e / e.sum(1, keepdims=True)

    # -- the noun --

    def resolve(self, p: Phrase) -> Resolved | None:
        if not p.noun:
            return None
        for e in endings(p.noun, p.said):
            if e in self.nouns:
                classes, kind = self.nouns[e]
                return Resolved(e, classes, kind, [1.0] * len(classes))
        v = self.vector(p.noun[-1])
        v = self.vector(p.said) if v is None else v
        if v is None or not (n := float(np.sqrt((v * v).sum()))) > 0:
            return None
        cos = self.class_vectors @ (v / n)
        near = [(self.class_ids[k], float(cos[k])) for k in np.argsort(-cos, kind="stable")[:5] if cos[k] >= self.rule["min_similarity"]]
        return Resolved(p.noun[-1], [c for c, _ in near], "nearest", [s for _, s in near]) if near else None

    def imagenet(self, p: Phrase) -> tuple[str, list[int], int] | None:
        if not self.crop_boxes:
            return None
        for e in endings(p.noun, p.said):
            if e in self.imagenet_nouns:
                level, classes = self.imagenet_nouns[e]
                return e, classes, level
        return None

    def names_a_class(self, p: Phrase) -> bool:
        r = self.resolve(p)
        return r is not None and r.kind in ("name", "kind_of")

    def wants_classes(self, p: Phrase) -> bool:
        wants = lambda q: not self.names_a_class(q) and self.imagenet(q) is not None
        return wants(p) or (p.landmark is not None and wants(p.landmark[1]))

    def source(self, p: Phrase, classified: tuple | None) -> tuple | None:
        lexical = self.resolve(p)
        if lexical and lexical.kind in ("name", "kind_of"):
            return ("classes", lexical)
        r = self.imagenet(p)
        if classified is not None and r is not None:
            return ("imagenet", r, classified, lexical if lexical and lexical.kind != "nearest" else None)
        return ("classes", lexical) if lexical else None

    # -- the candidates --

    def logit(self, f: dict[str, float]) -> float:
        return self.rule["bias"] + sum(self.rule["weights"].get(k, 0.0) * v for k, v in f.items())

    def candidates(self, p: Phrase, src: tuple, maps: Maps, rgb: np.ndarray, landmark: tuple[str, list[float]] | None) -> list[Candidate]:
        h, w = rgb.shape[:2]
        if src[0] == "classes":
            found = [(pk, maps.box_at(pk[0], pk[1]), None) for pk in maps.peaks(src[1].classes, 0.02, 30)]
        else:
            _, _, (boxes, scores, _), lexical = src
            found = [(pk, maps.box_at(pk[0], pk[1]), None) for pk in (maps.peaks(lexical.classes, 0.02, 30) if lexical else [])]
            found += [((0, 0, scores[k], -1), [b[0] / w, b[1] / h, b[2] / w, b[3] / h], k) for k, b in enumerate(boxes)]
        out: list[Candidate] = []
        for (row, col, score, cls), b, k in found:
            xyxy = [b[0] * w, b[1] * h, b[2] * w, b[3] * h]
            if xyxy[2] - xyxy[0] < 1 or xyxy[3] - xyxy[1] < 1:
                continue
            same = next((c for c in out if iou(c.xyxy, xyxy) > 0.6), None)
            if same is not None:
                if src[0] == "imagenet" and k is not None and same.classified is None:
                    self.imagenet_features(same.features, src[1], src[2][2][k], score)
                    same.classified = k
                    same.rank = self.logit(same.features)
                    same.confidence = 1 / (1 + math.exp(-same.rank))
                continue
            f = {name: 0.0 for name in FEATURES}
            f["colour"] = colour_share(rgb, xyxy, p.colours) if p.colours else 0.0
            f["colour_asked"] = float(bool(p.colours))
            f["relation"] = float(landmark is not None and iou(xyxy, landmark[1]) < 0.7 and holds(landmark[0], xyxy, landmark[1]))
            f["relation_asked"] = float(landmark is not None)
            if k is None:
                r = src[1] if src[0] == "classes" else src[3]
                f["score"], f["margin"], f["kind_" + r.kind] = score, score - maps.rival(row, col, r.classes), 1.0
                f["similarity"] = r.similarity[r.classes.index(cls)] if cls in r.classes else 0.0
                strength = score
            else:
                strength = self.imagenet_features(f, src[1], src[2][2][k], score)
            logit = self.logit(f)
            out.append(Candidate(xyxy, score, strength, f, k, 1 / (1 + math.exp(-logit)), logit))
        out.sort(key=lambda c: -c.rank)
        return out

    @staticmethod
    def imagenet_features(f: dict[str, float], r: tuple[str, list[int], int], probs: np.ndarray, objectness: float) -> float:
        mask = np.zeros(len(probs), bool)
        mask[r[1]] = True
        prob = float(probs[mask].sum())
        rival = float(probs[~mask].max()) if (~mask).any() else 0.0
        f.update(imagenet=1.0, imagenet_prob=prob, imagenet_margin=prob - rival, imagenet_objectness=objectness, imagenet_level=float(r[2]))
        return prob

    @staticmethod
    def select(p: Phrase, width: int, height: int, cands: list[Candidate], has_landmark: bool) -> list[Candidate]:
        """The words that select choose first; each confidence becomes the probability that the
        candidate is the one object the phrase means (see the server's `select`)."""
        top = cands[0].strength
        placed = lambda c: (not has_landmark or c.features["relation"] > 0) and (p.place is None or c.strength >= 0.4 * top)
        most = max([c.features["colour"] for c in cands if placed(c)], default=0.0)
        coloured = lambda c: not p.colours or most < 0.5 or c.features["colour"] >= 0.1 * most
        order = [i for i, c in enumerate(cands) if placed(c) and coloured(c)]
        rank = 0
        if p.place:
            place, rank = p.place

            def key(c: Candidate) -> float:
                b = c.xyxy
                cx, cy, area = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) * (b[3] - b[1])
                return {
                    "left": cx,
                    "right": -cx,
                    "top": cy,
                    "bottom": -cy,
                    "middle": math.hypot(cx - width / 2, cy - height / 2),
                    "largest": -area,
                    "smallest": area,
                    "nearest": -b[3],
                    "farthest": b[3],
                }[place]

            order.sort(key=lambda i: key(cands[i]))
        meant = [0.0] * len(cands)
        before = [1.0] + [0.0] * rank
        for i in order:
            q = cands[i].confidence
            meant[i] = q * before[rank]
            for k in range(rank, -1, -1):
                before[k] = before[k] * (1 - q) + (before[k - 1] * q if k > 0 else 0.0)
        ranked = sorted(zip(meant, cands), key=lambda mc: (-mc[0], -mc[1].rank))
        for m, c in ranked:
            c.confidence = m
        return [c for _, c in ranked]

    def answer(self, p: Phrase, maps: Maps, rgb: np.ndarray, classified: tuple | None, top_k: int, min_confidence: float | None) -> dict | None:
        """The route's answer on a photograph (None: the noun maps to nothing)."""
        src = self.source(p, classified)
        if src is None:
            return None
        t = self.rule["min_confidence"] if min_confidence is None else min_confidence
        landmark = None
        if p.landmark:
            ls = self.source(p.landmark[1], classified)
            lc = self.candidates(p.landmark[1], ls, maps, rgb, None) if ls else []
            landmark = (p.landmark[0], lc[0].xyxy) if lc else None
        cands = self.candidates(p, src, maps, rgb, landmark)
        route = "imagenet_class" if src[0] == "imagenet" else "nearest_noun" if src[1].kind == "nearest" else "detector_class"
        if not cands:
            return {"boxes": [], "found": False, "best_confidence": 0.0, "route": route}
        if not p.plural:
            cands = self.select(p, rgb.shape[1], rgb.shape[0], cands, landmark is not None)
        best = cands[0]
        found = best.confidence >= t
        box = lambda c: {"x1": c.xyxy[0], "y1": c.xyxy[1], "x2": c.xyxy[2], "y2": c.xyxy[3], "score": c.score, "confidence": c.confidence}
        if p.plural and found:
            objects = [box(c) for c in cands if c.confidence >= t]
            union = [min(o["x1"] for o in objects), min(o["y1"] for o in objects), max(o["x2"] for o in objects), max(o["y2"] for o in objects)]
            boxes = [dict(zip(("x1", "y1", "x2", "y2"), union), score=best.score, confidence=best.confidence, objects=objects)]
        else:
            boxes = [box(c) for c in cands[: max(top_k, 1)] if c.confidence >= t]
        if src[0] == "imagenet" and best.classified is None:
            route = "detector_class"  # the lexical reading beside ImageNet's is never the nearest name
        return {"boxes": boxes[: max(top_k, 1)], "found": found, "best_confidence": best.confidence, "route": route}
