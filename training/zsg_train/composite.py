"""Cut, paste and learn: real object cut-outs pasted onto real photographs and onto rendered
tables and rooms, with referring expressions that are true of the result.

After Dwibedi et al. (2017): what makes pasted training images teach real appearance is
variety in scale, flip, rotation, colour and blur, several blending modes (so no model can
learn the paste edge), occlusion and distractors. Boxes come exactly from the alpha masks (the
visible part, after later pastes cover earlier ones). Queries are made as `zsg synth` makes them
(src/synth/expressions.rs): from a meaning (`ref`: category, colour, position among several,
a relation to a landmark, plural), kept only when that meaning picks out exactly its targets
among everything visible, with the same phrasings. A cut-out may be called by its name, a
WordNet synonym or a superordinate name ("the fruit") when that is unambiguous; a colour is
used only where the cut-out's pixels say it clearly. Absent-object queries name something
that nothing visible may be called. A rendered background's own objects stay labelled and take
part in every query (as targets, landmarks and distractors).

Writes the dataset format v1 (docs/dataset.md), RGB only: the RGB-D path is not what these
images teach.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass, field
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

from .stamps import Cutout, load_rgba
from .wordnet import WordNet

# As in the synthetic generator: left/right needs this share of the width between candidates;
# visible objects and targets need these shares of the image's pixels.
MARGIN_U = 0.04
PRESENT_FRACTION = 0.0001
TARGET_FRACTION = 0.0012
# A cut-out more than this share of which is covered by later ones is no target (still present).
MAX_OCCLUDED = 0.5
# "next to": nearest within this share of the image diagonal and at most this ratio of the second.
NEXT_TO_MAX = 0.3
NEXT_TO_RATIO = 0.6
TEMPLATES = ["{}", "{}", "{}", "grab {}", "pick up {}", "{} please", "find {}", "point at {}", "where is {}", "give me {}", "show me {}", "look at {}"]
# Names that are plural already (one stamp shows several) or uncountable: never asked for as plurals.
_ALREADY_PLURAL = {"cherries", "grapes", "drums", "flowers", "scissors", "pliers", "binoculars", "pants", "glasses", "clothing", "footwear", "furniture", "cutlery", "fire"}
_IRREGULAR = {
    "mouse": "mice",
    "sheep": "sheep",
    "fish": "fish",
    "deer": "deer",
    "goose": "geese",
    "knife": "knives",
    "leaf": "leaves",
    "man": "men",
    "woman": "women",
    "child": "children",
    "person": "people",
    "moose": "moose",
    "bison": "bison",
    "shellfish": "shellfish",
    "cattle": "cattle",
    "lettuce": "lettuces",
    "wolf": "wolves",
    "calf": "calves",
    "shelf": "shelves",
    "firefighter": "firefighters",
}
# The renderer's categories, as a rendered background's objects are called (plus what a person
# would also call them).
# Photographs are kept decoded at this long side at most.
PHOTO_SIDE = 1280
# Synonyms and superordinate names are used only when all their words are this common in GloVe.
COMMON_WORDS = 50_000
_RENDER_ALIASES = {"coffee mug": ["mug", "cup"], "soda can": ["can"], "cereal box": ["box"], "flashlight": ["torch"], "marker": ["pen"]}


def plural(name: str) -> str:
    """The plural of a (possibly compound) noun: "soda can" -> "soda cans"."""
    *head, last = name.split()
    if last in _IRREGULAR:
        p = _IRREGULAR[last]
    elif last.endswith(("s", "x", "ch", "sh", "z")):
        p = last + "es"
    elif last.endswith("y") and last[-2:-1] not in "aeiou":
        p = last[:-1] + "ies"
    else:
        p = last + "s"
    return " ".join([*head, p])


@dataclass
class Thing:
    """An object in a composite: a pasted cut-out or a rendered background's object."""

    id: int
    name: str
    colour: str | None
    # Every name a query may call it by (name, synonyms, superordinate names).
    names: set[str]
    pixels: int = 0
    # Pixels it had when pasted (or rendered), to tell how much later pastes covered.
    pasted: int = 0
    bbox: list[int] = field(default_factory=list)
    center: tuple[float, float] = (0.0, 0.0)
    source: str = "cutout"


@dataclass(frozen=True)
class Settings:
    """How composites are made (recorded in dataset.json)."""

    width: int = 640
    height: int = 480
    min_objects: int = 2
    max_objects: int = 8
    # Share of images holding several cut-outs of one name (position and colour contrasts).
    same_name: float = 0.5
    # Share of images with one more query naming nothing visible.
    absent: float = 0.3
    # Share of images pasted onto a rendered frame (the rest onto photographs).
    on_renders: float = 0.4
    # Long side of a cut-out as a share of the image's short side (log-uniform).
    min_scale: float = 0.12
    max_scale: float = 0.7
    queries: int = 3
    disambiguation: float = 0.5


class Backgrounds:
    """Photographs (any image files) and rendered frames (a `zsg synth` dataset) to paste onto."""

    def __init__(self, photos: list[Path], renders: list[Path]):
        self.photos = photos
        # Decoded once per worker, scaled to at most this long side (wallpapers are up to 4K PNGs).
        self._decoded: dict[Path, np.ndarray] = {}
        self.renders: list[tuple[Path, dict]] = []
        for d in renders:
            for line in (d / "scenes.jsonl").read_text().splitlines():
                if line.strip():
                    self.renders.append((d, json.loads(line)))
        if not photos and not self.renders:
            raise ValueError("no backgrounds: give photographs (--backgrounds) or rendered scenes (--renders)")

    def photo(self, rng: random.Random, w: int, h: int) -> np.ndarray:
        path = rng.choice(self.photos)
        if path not in self._decoded:
            img = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            f = PHOTO_SIDE / max(img.shape[:2])
            self._decoded[path] = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else img
        img = self._decoded[path]
        ih, iw = img.shape[:2]
        # A random crop of the frame's aspect covering 30-100 % of the photograph's width.
        cw = int(iw * rng.uniform(0.3, 1.0))
        ch = int(cw * h / w)
        if ch > ih:
            ch, cw = ih, int(ih * w / h)
        x0, y0 = rng.randint(0, iw - cw), rng.randint(0, ih - ch)
        out = cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_AREA)
        return out[:, ::-1].copy() if rng.random() < 0.5 else out

    def render(self, rng: random.Random, w: int, h: int, names: NameBook) -> tuple[np.ndarray, np.ndarray, list[Thing]]:
        d, scene = rng.choice(self.renders)
        rgb = cv2.cvtColor(cv2.imread(str(d / scene["image"]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        mask = cv2.imread(str(d / scene["mask"]), cv2.IMREAD_UNCHANGED).astype(np.int32)
        if rgb.shape[:2] != (h, w):
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)
        things = []
        for o in scene["objects"]:
            n = int((mask == o["id"]).sum())
            if n:
                things.append(Thing(o["id"], o["category"], o["colour"], names.render_names(o["category"]), pasted=n, source="render"))
        return rgb, mask, things


class NameBook:
    """What a rendered category may be called (WordNet, once per category)."""

    def __init__(self, wordnet: WordNet, vocabulary: set[str] | None):
        self.wn, self.vocab = wordnet, vocabulary
        self._cache: dict[str, set[str]] = {}

    def render_names(self, category: str) -> set[str]:
        if category not in self._cache:
            head = category.split()[-1]
            extra = [*_RENDER_ALIASES.get(category, []), *self.wn.hypernyms(category if self.wn.sense(category) else head)]
            ok = [n for n in extra if not self.vocab or all(w in self.vocab for w in n.split())]
            self._cache[category] = {category, *ok}
        return self._cache[category]


def _rotate(rgba: np.ndarray, angle: float) -> np.ndarray:
    h, w = rgba.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0)
    c, s = abs(m[0, 0]), abs(m[0, 1])
    nw, nh = int(h * s + w * c), int(h * c + w * s)
    m[0, 2] += nw / 2 - w / 2
    m[1, 2] += nh / 2 - h / 2
    return cv2.warpAffine(rgba, m, (nw, nh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))


def _jitter(rgb: np.ndarray, rng: random.Random) -> np.ndarray:
    """Brightness, contrast and saturation; hue kept (colour words must stay true)."""
    x = rgb.astype(np.float32)
    x = (x - 128) * rng.uniform(0.75, 1.25) + 128 + rng.uniform(-30, 30)
    x = np.clip(x, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(0.75, 1.2), 0, 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)


def paste(canvas: np.ndarray, labels: np.ndarray, rgba: np.ndarray, thing_id: int, rng: random.Random, settings: Settings, allow_poisson: bool) -> int:
    """Pastes one cut-out at a random place, scale, rotation and flip with a random blending mode;
    returns how many pixels it covers (its id written into `labels` there)."""
    h, w = canvas.shape[:2]
    ys, xs = np.nonzero(rgba[..., 3] > 16)
    rgba = rgba[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    if rng.random() < 0.5:
        rgba = rgba[:, ::-1]
    if rng.random() < 0.5:
        rgba = _rotate(np.ascontiguousarray(rgba), rng.uniform(-25, 25))
    long_side = math.exp(rng.uniform(math.log(settings.min_scale), math.log(settings.max_scale))) * min(w, h)
    f = long_side / max(rgba.shape[:2])
    nw, nh = max(4, int(rgba.shape[1] * f)), max(4, int(rgba.shape[0] * f))
    rgba = cv2.resize(np.ascontiguousarray(rgba), (nw, nh), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    rgb, alpha = _jitter(rgba[..., :3], rng), rgba[..., 3].astype(np.float32) / 255
    if rng.random() < 0.3:
        s = rng.uniform(0.4, 1.4)
        rgb = cv2.GaussianBlur(rgb, (0, 0), s)
        alpha = cv2.GaussianBlur(alpha, (0, 0), s)
    # Up to a quarter of it may lie outside the frame.
    x0 = rng.randint(-nw // 4, w - 3 * nw // 4) if nw < w else rng.randint(w - nw, 0)
    y0 = rng.randint(-nh // 4, h - 3 * nh // 4) if nh < h else rng.randint(h - nh, 0)
    cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x0 + nw), min(h, y0 + nh)
    if cx1 <= cx0 or cy1 <= cy0:
        return 0
    sub_rgb = rgb[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0].astype(np.float32)
    sub_a = alpha[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    mode = rng.choices(["alpha", "hard", "feather", "poisson"], weights=[3, 2, 3, 2 if allow_poisson else 0])[0]
    if mode == "hard":
        sub_a = (sub_a > 0.5).astype(np.float32)
    elif mode == "feather":
        sub_a = cv2.GaussianBlur(cv2.erode(sub_a, np.ones((3, 3), np.uint8)), (0, 0), rng.uniform(1, 2.5))
    region = canvas[cy0:cy1, cx0:cx1]
    if rng.random() < 0.25:
        # A soft shadow below and to one side, as under a lamp.
        dx, dy = rng.randint(-8, 8), rng.randint(2, 12)
        sh = np.roll(np.roll(cv2.GaussianBlur(sub_a, (0, 0), 4), dy, 0), dx, 1) * rng.uniform(0.2, 0.45)
        region[:] = (region * (1 - sh[..., None])).astype(np.uint8)
    if mode == "poisson" and (cx1 - cx0) > 8 and (cy1 - cy0) > 8:
        try:
            m = ((sub_a > 0.5) * 255).astype(np.uint8)
            m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 0
            centre = ((cx0 + cx1) // 2, (cy0 + cy1) // 2)
            out = cv2.seamlessClone(np.ascontiguousarray(sub_rgb.astype(np.uint8)), canvas, m, centre, cv2.NORMAL_CLONE)
            canvas[:] = out
        except cv2.error:
            mode = "alpha"
    if mode != "poisson":
        region[:] = (sub_rgb * sub_a[..., None] + region * (1 - sub_a[..., None])).astype(np.uint8)
    covered = sub_a > 0.5
    labels[cy0:cy1, cx0:cx1][covered] = thing_id
    return int(covered.sum())


def measure(things: list[Thing], labels: np.ndarray) -> None:
    """Each thing's visible pixels, box and centre, from the label map."""
    for t in things:
        ys, xs = np.nonzero(labels == t.id)
        t.pixels = len(xs)
        if t.pixels:
            t.bbox = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]
            t.center = (float(xs.mean()), float(ys.mean()))


@dataclass(frozen=True)
class Ref:
    """A query's meaning, as `zsg synth` records it."""

    category: str
    colour: str | None = None
    relation: str | None = None
    landmark: str | None = None
    plural: bool = False


def resolve(r: Ref, things: list[Thing], w: int, h: int) -> list[int] | None:
    """The ids `r` picks out among the visible things, or None when ambiguous or empty."""
    seen = [t for t in things if t.pixels >= PRESENT_FRACTION * w * h]
    cands = [t for t in seen if r.category in t.names and (r.colour is None or t.colour == r.colour)]
    if not cands:
        return None
    if r.relation is None:
        if r.plural:
            return [t.id for t in cands] if len(cands) >= 2 else None
        return [cands[0].id] if len(cands) == 1 else None
    if r.plural:
        return None
    mu = MARGIN_U * w
    if r.relation in ("leftmost", "rightmost"):
        if len(cands) < 2:
            return None
        sign = 1 if r.relation == "leftmost" else -1
        s = sorted(cands, key=lambda t: sign * t.center[0])
        return [s[0].id] if sign * (s[1].center[0] - s[0].center[0]) >= mu else None
    landmarks = [t for t in seen if r.landmark in t.names]
    if len(landmarks) != 1 or any(r.landmark in t.names for t in cands) or landmarks[0] in cands:
        return None
    lm = landmarks[0]
    if r.relation == "next_to":
        diag = math.hypot(w, h)
        d = sorted((math.dist(t.center, lm.center), t.id) for t in cands)
        ok = d[0][0] <= NEXT_TO_MAX * diag and (len(d) == 1 or d[0][0] <= NEXT_TO_RATIO * d[1][0])
        return [d[0][1]] if ok else None
    sign = 1 if r.relation == "left_of" else -1
    off = [sign * (lm.center[0] - t.center[0]) for t in cands]
    if any(abs(o) < mu for o in off):
        return None
    sat = [t for t, o in zip(cands, off) if o >= mu]
    return [sat[0].id] if len(sat) == 1 else None


def phrase(r: Ref, template: int) -> str:
    """The words for a meaning, as the synthetic generator phrases them."""
    n = plural(r.category) if r.plural else r.category
    if r.relation is None:
        np_ = f"the {r.colour} {n}" if r.colour else f"the {n}"
    elif r.relation in ("leftmost", "rightmost"):
        np_ = f"the {r.relation} {n}"
    elif r.relation == "next_to":
        np_ = f"the {n} {'next to' if template % 2 == 0 else 'beside'} the {r.landmark}"
    else:
        np_ = f"the {n} {'left' if r.relation == 'left_of' else 'right'} of the {r.landmark}"
    return TEMPLATES[template % len(TEMPLATES)].format(np_)


def candidates(things: list[Thing], w: int, h: int, rng: random.Random) -> list[tuple[Ref, list[int]]]:
    """Every meaning that resolves to targets big enough and not mostly covered."""
    seen = [t for t in things if t.pixels >= PRESENT_FRACTION * w * h]
    ok = {t.id for t in seen if t.pixels >= TARGET_FRACTION * w * h and t.pixels >= (1 - MAX_OCCLUDED) * t.pasted}
    # Each thing is asked for by its own name mostly, sometimes by another one it has.
    names = set()
    for t in seen:
        names.add(t.name)
        others = sorted(t.names - {t.name})
        if others and rng.random() < 0.25:
            names.add(rng.choice(others))
    out = []

    def push(r: Ref) -> None:
        ids = resolve(r, things, w, h)
        if ids and all(i in ok for i in ids):
            out.append((r, ids))

    for n in sorted(names):
        push(Ref(n))
        if n not in _ALREADY_PLURAL:
            push(Ref(n, plural=True))
        for c in sorted({t.colour for t in seen if n in t.names and t.colour}):
            push(Ref(n, colour=c))
        for rel in ("leftmost", "rightmost"):
            push(Ref(n, relation=rel))
        for lm in sorted({t.name for t in seen} - {n}):
            for rel in ("left_of", "right_of", "next_to"):
                push(Ref(n, relation=rel, landmark=lm))
    return out


def label(r: Ref, ids: list[int], things: list[Thing]) -> dict:
    """target_kind, needs and disambiguation of a resolved meaning (as the synthetic generator)."""
    same = sum(1 for t in things if t.pixels and r.category in t.names)
    kind = "plural" if r.plural else "spatial" if r.relation else "attribute" if r.colour else "category"
    disamb = not r.plural and same >= 2
    needs = ("position" if r.relation else "colour") if disamb else "category"
    return {"target_kind": kind, "needs": needs, "disambiguation": disamb}


def pick(cands: list[tuple[Ref, list[int]]], k: int, disambiguation: float, rng: random.Random) -> list[tuple[Ref, list[int]]]:
    """`k` distinct meanings, a share `disambiguation` of them contrasting same-name objects; the
    others mostly name their target by category (or colour), as people do, and less often relate
    it to a landmark (relations are many times more numerous among the candidates)."""
    rng.shuffle(cands)
    hard = [c for c in cands if not c[0].plural and (c[0].colour or c[0].relation in ("leftmost", "rightmost"))]
    easy = [c for c in cands if c not in hard]
    weight = lambda r: 1.0 if r.landmark else 3.0 if r.relation is None and not r.plural else 2.0
    out = []
    for _ in range(k):
        pool = hard if hard and (rng.random() < disambiguation or not easy) else easy
        if not pool:
            break
        i = rng.choices(range(len(pool)), weights=[weight(r) for r, _ in pool])[0]
        out.append(pool.pop(i))
    return out


class Composer:
    """Makes one composite and its queries from a seed (so any worker makes the same image)."""

    def __init__(self, cutouts: list[Cutout], stamps_dir: Path, backgrounds: Backgrounds, names: NameBook, settings: Settings):
        self.cutouts, self.dir, self.bg, self.names, self.s = cutouts, stamps_dir, backgrounds, names, settings
        self.by_name: dict[str, list[int]] = {}
        for i, c in enumerate(cutouts):
            self.by_name.setdefault(c.name, []).append(i)
        self.names_list = sorted(self.by_name)
        self.all_names = sorted(
            {c.name for c in cutouts}
            | {"bowl", "cap", "cereal box", "coffee mug", "flashlight", "soda can", "bottle", "box", "ball", "glass", "plate", "book", "apple", "banana", "marker", "can", "sponge", "lemon"}
        )
        self._pixels: dict[int, np.ndarray] = {}

    def rgba(self, i: int) -> np.ndarray:
        if i not in self._pixels:
            self._pixels[i] = load_rgba(self.dir / self.cutouts[i].path)
        return self._pixels[i]

    def make(self, seed: int) -> tuple[np.ndarray, list[Thing], list[dict], str]:
        s, rng = self.s, random.Random(seed)
        w, h = s.width, s.height
        if self.bg.renders and (not self.bg.photos or rng.random() < s.on_renders):
            canvas, labels, things = self.bg.render(rng, w, h, self.names)
            style = "composite-render"
        else:
            canvas, labels, things = self.bg.photo(rng, w, h), np.zeros((h, w), np.int32), []
            style = "composite-photo"
        # Names drawn evenly, then one of their stamps (ten gravestones are still one name).
        picks = [rng.choice(self.by_name[rng.choice(self.names_list)]) for _ in range(rng.randint(s.min_objects, s.max_objects))]
        if rng.random() < s.same_name:
            # Several of one name: other stamps of it, or the same stamp again.
            name = self.cutouts[picks[0]].name
            for j in range(1, min(len(picks), rng.randint(2, 3))):
                picks[j] = rng.choice(self.by_name[name])
        next_id = 1000
        for i in picks:
            c = self.cutouts[i]
            n = paste(canvas, labels, self.rgba(i), next_id, rng, s, allow_poisson=c.colour is None)
            if n:
                things.append(Thing(next_id, c.name, c.colour, c.names(), pasted=n))
            next_id += 1
        measure(things, labels)
        chosen = pick(candidates(things, w, h, rng), s.queries, s.disambiguation, rng)
        queries = []
        for r, ids in chosen:
            by_id = {t.id: t for t in things}
            queries.append(
                {
                    "query": phrase(r, rng.randrange(len(TEMPLATES))),
                    "boxes": [by_id[i].bbox for i in ids],
                    "target_ids": ids,
                    "ref": {k: v for k, v in vars(r).items() if v},
                    **label(r, ids, things),
                }
            )
        if rng.random() < s.absent:
            present = set().union(*(t.names for t in things if t.pixels)) if things else set()
            free = [n for n in self.all_names if n not in present]
            if free:
                n = rng.choice(free)
                queries.append(
                    {
                        "query": phrase(Ref(n), rng.randrange(len(TEMPLATES))),
                        "boxes": [],
                        "absent": True,
                        "target_kind": "category",
                        "needs": "category",
                        "disambiguation": False,
                        "ref": {"category": n},
                    }
                )
        return canvas, things, queries, style


_composer: Composer | None = None


def _init(composer: Composer) -> None:
    global _composer
    _composer = composer


def _one(args: tuple[int, int, str, Path]) -> tuple[int, list[dict], dict]:
    index, seed, split, out = args
    assert _composer is not None
    canvas, things, queries, style = _composer.make(seed)
    name = f"rgb/{index:06d}.jpg"
    quality = random.Random(seed).randint(80, 95)
    cv2.imwrite(str(out / name), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    h, w = canvas.shape[:2]
    samples = [{"version": 1, "id": f"c{index:06d}_{k}", "image": name, "width": w, "height": h, "style": style, "split": split, "scene": f"c{index:06d}", **q} for k, q in enumerate(queries)]
    scene = {
        "version": 1,
        "scene": f"c{index:06d}",
        "image": name,
        "style": style,
        "split": split,
        "width": w,
        "height": h,
        "objects": [{"id": t.id, "category": t.name, "colour": t.colour, "bbox": t.bbox, "pixels": t.pixels, "center_px": list(t.center), "source": t.source} for t in things if t.pixels],
    }
    return index, samples, scene


def generate(composer: Composer, out: Path, images: int, seed: int, split: str, workers: int = 2) -> int:
    """Writes `images` composites (seeded by `seed` and their index) into `out`; returns the query count."""
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    jobs = [(i, seed * 1_000_003 + i, split, out) for i in range(images)]
    with Pool(workers, initializer=_init, initargs=(composer,)) as pool:
        results = sorted(pool.imap_unordered(_one, jobs, chunksize=8))
    n = 0
    with open(out / "samples.jsonl", "w") as fs, open(out / "scenes.jsonl", "w") as fc:
        for _, samples, scene in results:
            for s in samples:
                fs.write(json.dumps(s) + "\n")
            n += len(samples)
            fc.write(json.dumps(scene) + "\n")
    return n


def photo_backgrounds(root: Path | None = None) -> list[Path]:
    """The packaged wallpapers `backgrounds.json` lists, where `make cutouts` unpacked them."""
    import os

    base = root or Path(os.environ.get("ZSG_BACKGROUNDS_DIR", Path.home() / ".cache" / "zsg-serve" / "wallpapers"))
    listed = json.loads((Path(__file__).parent / "backgrounds.json").read_text())["packages"]
    paths = [base / p for files in listed.values() for p in files]
    missing = [p for p in paths if not p.exists()]
    if missing:
        raise FileNotFoundError(f"{missing[0]} (and {len(missing) - 1} more): the wallpaper packages are not unpacked; run `make cutouts` (or set ZSG_BACKGROUNDS_DIR)")
    return paths


def make_dataset(out: Path, images: int, seed: int, split: str, renders: list[Path], photos: bool, absent: float, on_renders: float, workers: int) -> int:
    """`python -m zsg_train composite`: the catalogue, the backgrounds, then `images` composites."""
    from .stamps import PACKAGE, PACKAGE_VERSION, catalogue, default_dir
    from .words import _glove

    glove = _glove()[0]
    vocabulary = set(glove)
    wn = WordNet()
    cutouts = catalogue(default_dir(), wn, vocabulary, set(glove[:COMMON_WORDS]))
    settings = Settings(absent=absent, on_renders=on_renders if photos else 1.0)
    composer = Composer(cutouts, default_dir(), Backgrounds(photo_backgrounds() if photos else [], renders), NameBook(wn, vocabulary), settings)
    out.mkdir(parents=True, exist_ok=True)
    n = generate(composer, out, images, seed, split, workers)
    meta = {
        "generator": "python -m zsg_train composite",
        "seed": seed,
        "images": images,
        "split": split,
        "settings": vars(settings),
        "renders": [str(r) for r in renders],
        "photos": photos,
        "cutouts": {"package": f"{PACKAGE} {PACKAGE_VERSION} (Debian, GPL-2)", "count": len(cutouts), "names": len({c.name for c in cutouts})},
    }
    (out / "dataset.json").write_text(json.dumps(meta, indent=1) + "\n")
    return n
