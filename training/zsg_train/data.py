"""Datasets in the zsg format (docs/dataset.md): preprocessing exactly as the server does it
(CLAHE on Y in YUV, resize to the model's input), a preprocessed-image cache, augmentation that
keeps the phrase true, and batches grouped by image so the backbone runs once per image."""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from .formats import Sample
from .words import WordVectors, tokenize

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)

# Words a horizontal flip must swap to keep a phrase true.
_FLIP = {"left": "right", "right": "left", "leftmost": "rightmost", "rightmost": "leftmost"}


@dataclass(frozen=True)
class Preprocess:
    """The server-side preprocessing, as recorded in the bundle manifest."""

    size: int = 300
    clahe: bool = True
    clip_limit: float = 2.0
    tile_grid: int = 8
    # Where CLAHE runs: on the frame as it comes ("frame"), or after the resize, on the model's
    # input ("model_input": a fraction of the pixels for a camera frame).
    clahe_at: str = "frame"

    @classmethod
    def from_manifest(cls, m: dict) -> Preprocess:
        """The preprocessing a bundle's manifest records."""
        c = m["clahe"]
        return cls(size=m["image"]["width"], clahe=c["enabled"], clip_limit=c["clip_limit"], tile_grid=c["tile_grid"][0], clahe_at=c.get("at", "frame"))

    def key(self) -> str:
        at = "" if self.clahe_at == "frame" else f"_{self.clahe_at}"
        return f"{self.size}_{int(self.clahe)}_{self.clip_limit}_{self.tile_grid}{at}"

    def equalise(self, rgb: np.ndarray) -> np.ndarray:
        """CLAHE on Y in YUV."""
        yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)
        c = cv2.createCLAHE(clipLimit=self.clip_limit, tileGridSize=(self.tile_grid, self.tile_grid))
        yuv[..., 0] = c.apply(np.ascontiguousarray(yuv[..., 0]))
        return cv2.cvtColor(yuv, cv2.COLOR_YUV2RGB)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 RGB [H, W, 3] -> uint8 RGB [size, size, 3]."""
        if self.clahe and self.clahe_at == "frame":
            rgb = self.equalise(rgb)
        out = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_LINEAR)
        return self.equalise(out) if self.clahe and self.clahe_at == "model_input" else out


def read_samples(directory: Path) -> list[dict]:
    """The samples of a dataset directory, each checked against the format (`formats.Sample`)."""
    path = directory / "samples.jsonl"
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            s = json.loads(line)
            Sample.from_json(s, f"{path}:{n}")
            out.append(s)
    return out


def norm_box(box: list[float], w: int, h: int) -> list[float]:
    """Pixel [x1, y1, x2, y2] -> (y1, x1, y2, x2) in [-1, 1]."""
    x1, y1, x2, y2 = box
    return [y1 / h * 2 - 1, x1 / w * 2 - 1, y2 / h * 2 - 1, x2 / w * 2 - 1]


# The target of a query naming nothing in the image: an empty box, which no anchor overlaps.
NO_BOX = [0.0, 0.0, 0.0, 0.0]


def union(boxes: list[list[float]]) -> list[float]:
    if not boxes:
        return list(NO_BOX)
    return [min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes)]


def is_absent(sample: dict) -> bool:
    """A query naming nothing in the image: its right answer is "not found"."""
    return bool(sample.get("absent")) or not sample["boxes"]


def _load(args: tuple[str, Preprocess]) -> np.ndarray:
    path, pre = args
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"cannot read image {path}")
    return pre(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _pixel_cache(directory: Path, images: list[str], pre: Preprocess, workers: int) -> np.ndarray:
    cache = directory / f".cache_{pre.key()}.npy"
    if not (cache.exists() and np.load(cache, mmap_mode="r").shape[0] == len(images)):
        jobs = [(str(directory / p), pre) for p in images]
        with Pool(workers) as pool:
            arr = np.stack(pool.map(_load, jobs, chunksize=16))
        tmp = cache.with_suffix(".tmp.npy")
        np.save(tmp, arr)
        tmp.replace(cache)
    return np.load(cache, mmap_mode="r")


def _token_cache(directory: Path, images: list[str], pixels: np.ndarray, frozen: Callable[[torch.Tensor], torch.Tensor], key: str, what: str, chunk: int = 16) -> np.ndarray:
    """A frozen part's output (a trunk's tokens, a detector's class heat-maps) for every image of a
    directory, computed once (bfloat16 on a CPU, about twice as fast as float32 there) into
    `.tokens_<key>.npy` (float16) beside it."""
    cache = directory / f".tokens_{key}.npy"
    if cache.exists() and np.load(cache, mmap_mode="r").shape[0] == len(images):
        return np.load(cache, mmap_mode="r")
    tmp = cache.with_suffix(".tmp.npy")
    out = None
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        for start in tqdm(range(0, len(images), chunk), desc=f"{what} of {directory.name}", mininterval=10):
            t = frozen(to_tensor(np.asarray(pixels[start : start + chunk]))).float().numpy().astype(np.float16)
            if out is None:
                out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float16, shape=(len(images), *t.shape[1:]))
            out[start : start + len(t)] = t
    assert out is not None
    out.flush()
    del out
    tmp.replace(cache)
    return np.load(cache, mmap_mode="r")


class GroundingData:
    """All samples of one or more dataset directories, their images preprocessed once into a
    per-directory cache (`.cache_<preprocessing>.npy`, memory-mapped)."""

    def __init__(self, directories: Path | list[Path], pre: Preprocess, words: WordVectors, max_len: int = 50, workers: int = 2):
        dirs = [directories] if isinstance(directories, Path) else list(directories)
        self.pre, self.words, self.max_len = pre, words, max_len
        self.samples: list[dict] = []
        self.by_image: dict[int, list[int]] = {}
        self._pixels: list[tuple[np.ndarray, int]] = []  # (cache of the image's directory, row in it)
        self._dirs: list[tuple[Path, list[str], np.ndarray]] = []
        # Frozen parts' outputs per image (`attach_tokens`: "tokens" of a ViT trunk, "heat" of the
        # class-cue detector), each as (cache, row) like the pixels.
        self._frozen: dict[str, list[tuple[np.ndarray, int]]] = {}
        for directory in dirs:
            samples = read_samples(directory)
            images = sorted({s["image"] for s in samples})
            cache = _pixel_cache(directory, images, pre, workers)
            self._dirs.append((directory, images, cache))
            first = len(self._pixels)
            self._pixels += [(cache, i) for i in range(len(images))]
            row = {p: first + i for i, p in enumerate(images)}
            for s in samples:
                self.by_image.setdefault(row[s["image"]], []).append(len(self.samples))
                self.samples.append(s)
        self._vocab = words.index()

    @staticmethod
    def read(directory: Path) -> list[dict]:
        """A directory's samples, checked (`read_samples`)."""
        return read_samples(directory)

    @property
    def image_count(self) -> int:
        return len(self._pixels)

    def attach_tokens(self, name: str, frozen: Callable[[torch.Tensor], torch.Tensor], key: str) -> None:
        """Use a frozen part's output (`name`: "tokens" or "heat"; `frozen` in eval mode), cached per
        directory, instead of running it per batch (the images are then not augmented: that output
        is fixed)."""
        rows: list[tuple[np.ndarray, int]] = []
        for directory, images, pixels in self._dirs:
            cache = _token_cache(directory, images, pixels, frozen, key, name)
            rows += [(cache, i) for i in range(len(images))]
        self._frozen[name] = rows

    @property
    def has_tokens(self) -> bool:
        return bool(self._frozen)

    def frozen(self, name: str, image: int) -> np.ndarray | None:
        """A frozen part's cached output for an image (float16), or None where none is attached."""
        rows = self._frozen.get(name)
        if rows is None:
            return None
        cache, row = rows[image]
        return np.asarray(cache[row])

    def pixels(self, image: int) -> np.ndarray:
        """The preprocessed uint8 RGB image [size, size, 3]."""
        cache, row = self._pixels[image]
        return np.asarray(cache[row])

    def encode_query(self, text: str, flip: bool = False) -> tuple[np.ndarray, int]:
        toks = tokenize(text)[: self.max_len]
        if flip:
            toks = [_FLIP.get(t, t) for t in toks]
        vec = np.zeros((max(len(toks), 1), self.words.dim), np.float32)
        for t, tok in enumerate(toks):
            i = self._vocab.get(tok)
            if i is not None:
                vec[t] = self.words.vectors[i]
        return vec, max(len(toks), 1)

    def instances(self, s: dict) -> list[list[float]]:
        """Each referred object's box (several for a plural query), normalised."""
        return [norm_box(b, s["width"], s["height"]) for b in s["boxes"]]


def to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 [B, H, W, 3] -> normalised float [B, 3, H, W]."""
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255)
    mean = torch.tensor(MEAN).view(1, 3, 1, 1)
    std = torch.tensor(STD).view(1, 3, 1, 1)
    return (x - mean) / std


def pad_queries(vecs: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    t = max(v.shape[0] for v in vecs)
    out = np.zeros((len(vecs), t, vecs[0].shape[1]), np.float32)
    for i, v in enumerate(vecs):
        out[i, : v.shape[0]] = v
    return torch.from_numpy(out), torch.tensor([v.shape[0] for v in vecs], dtype=torch.long)


@dataclass
class Batch:
    """Images once, queries many: `owner[k]` is the image index of query k."""

    images: torch.Tensor
    qvec: torch.Tensor
    qlens: torch.Tensor
    owner: torch.Tensor
    # The answer box of each query (the union of its objects' boxes), [Q, 4].
    targets: torch.Tensor
    sample_ids: list[int]
    # Each query's object boxes, padded with empty boxes to the batch's most, [Q, K, 4]: the
    # positives of a model that finds a plural query's objects one by one.
    instances: torch.Tensor
    # Whether each query is plural, [Q]: the target of such a model's plurality output.
    plural: torch.Tensor
    # A frozen trunk's cached tokens per image, [B, T, C], where the data has them.
    tokens: torch.Tensor | None = None
    # The class-cue detector's cached heat-maps per image, [B, classes, h, w], where the data has them.
    heat: torch.Tensor | None = None

    def instance_mask(self) -> torch.Tensor:
        """[Q, K]: which of `instances` are real boxes (the padding is empty)."""
        return (self.instances[..., 2:] > self.instances[..., :2]).all(-1)


def pad_instances(boxes: list[list[list[float]]]) -> torch.Tensor:
    """Per-query box lists -> [Q, K, 4], padded with empty boxes (IoU 0 with every anchor); a
    query naming nothing in the image has only padding, so no positive anchor."""
    k = max(1, max(len(b) for b in boxes))
    return torch.tensor([b + [[0.0, 0.0, 0.0, 0.0]] * (k - len(b)) for b in boxes], dtype=torch.float32)


def concat(a: Batch, b: Batch) -> Batch:
    """One batch holding both (e.g. few-shot samples and replayed training samples)."""
    t = max(a.qvec.shape[1], b.qvec.shape[1])
    pad = lambda q: torch.nn.functional.pad(q, (0, 0, 0, t - q.shape[1]))
    k = max(a.instances.shape[1], b.instances.shape[1])
    pad_k = lambda x: torch.nn.functional.pad(x, (0, 0, 0, k - x.shape[1]))
    return Batch(
        torch.cat([a.images, b.images]),
        torch.cat([pad(a.qvec), pad(b.qvec)]),
        torch.cat([a.qlens, b.qlens]),
        torch.cat([a.owner, b.owner + a.images.shape[0]]),
        torch.cat([a.targets, b.targets]),
        a.sample_ids + b.sample_ids,
        torch.cat([pad_k(a.instances), pad_k(b.instances)]),
        torch.cat([a.plural, b.plural]),
        torch.cat([a.tokens, b.tokens]) if a.tokens is not None and b.tokens is not None else None,
        torch.cat([a.heat, b.heat]) if a.heat is not None and b.heat is not None else None,
    )


def _augment(img: np.ndarray, boxes: list[list[float]], rng: random.Random) -> tuple[np.ndarray, list[list[float]], bool]:
    """Photometric jitter without hue change, a crop that keeps every target whole, and a flip.
    Boxes are (y1, x1, y2, x2) in [-1, 1]."""
    size = img.shape[0]
    out = img.astype(np.float32)
    out = (out - 128) * rng.uniform(0.75, 1.3) + 128 + rng.uniform(-25, 25)
    if boxes and rng.random() < 0.4:
        u = union(boxes)
        lo_y, lo_x, hi_y, hi_x = (np.array(u) + 1) / 2 * size
        scale = rng.uniform(0.6, 1.0)
        ch = cw = int(size * scale)
        if hi_y - lo_y < ch and hi_x - lo_x < cw:
            y0 = rng.uniform(max(0, hi_y - ch), min(lo_y, size - ch))
            x0 = rng.uniform(max(0, hi_x - cw), min(lo_x, size - cw))
            y0, x0 = int(y0), int(x0)
            out = cv2.resize(out[y0 : y0 + ch, x0 : x0 + cw], (size, size), interpolation=cv2.INTER_LINEAR)
            f = lambda v, o: ((v + 1) / 2 * size - o) / ch * 2 - 1
            boxes = [[f(b[0], y0), f(b[1], x0), f(b[2], y0), f(b[3], x0)] for b in boxes]
    flip = rng.random() < 0.5
    if flip:
        out = out[:, ::-1]
        boxes = [[b[0], -b[3], b[2], -b[1]] for b in boxes]
    return np.clip(out, 0, 255).astype(np.uint8), boxes, flip


def is_plural(sample: dict) -> bool:
    """A query whose answer is the box around several objects ("the soda cans")."""
    return sample.get("target_kind") == "plural" or len(sample["boxes"]) > 1


def pick_queries(sids: list[int], k: int, weights: list[float], rng: random.Random) -> list[int]:
    """`k` of `sids` drawn without replacement, each with odds proportional to its weight
    (Efraimidis-Spirakis keys); uniform weights draw exactly as `rng.sample` does."""
    if len(set(weights)) <= 1:
        return rng.sample(sids, min(len(sids), k))
    keys = [rng.random() ** (1.0 / w) for w in weights]
    return [sids[i] for i in sorted(range(len(sids)), key=keys.__getitem__, reverse=True)[:k]]


def batches(data: GroundingData, images_per_batch: int, rng: random.Random, augment: bool, queries_per_image: int = 3, plural_weight: float = 1.0):
    """Endless (if augment) or one-pass batches of images with up to `queries_per_image` queries
    each. When augmenting with `plural_weight` w != 1 (plurals are a small share of the queries
    and the hardest kind), an image holding a plural query is drawn with odds w against one that
    does not (with replacement, an epoch's worth of images at a time), and within an image a plural
    query is drawn with odds w against another query."""
    images = list(data.by_image)
    odds = [plural_weight if any(is_plural(data.samples[s]) for s in data.by_image[i]) else 1.0 for i in images]
    order = images
    while True:
        if augment and plural_weight != 1.0:
            order = rng.choices(images, weights=odds, k=len(images))
        elif augment:
            rng.shuffle(order)
        for start in range(0, len(order), images_per_batch):
            imgs, vecs, owner, instances, ids = [], [], [], [], []
            frozen: dict[str, list[np.ndarray]] = {"tokens": [], "heat": []}
            for img_idx in order[start : start + images_per_batch]:
                sids = data.by_image[img_idx]
                if augment:
                    weights = [plural_weight if is_plural(data.samples[s]) else 1.0 for s in sids]
                    sids = pick_queries(sids, queries_per_image, weights, rng)
                per_query = [data.instances(data.samples[s]) for s in sids]
                img = data.pixels(img_idx)
                flip = False
                if augment and not data.has_tokens:
                    img, flat, flip = _augment(img, [b for q in per_query for b in q], rng)
                    it = iter(flat)
                    per_query = [[next(it) for _ in q] for q in per_query]
                for s, b in zip(sids, per_query):
                    v, _ = data.encode_query(data.samples[s]["query"], flip)
                    vecs.append(v)
                    owner.append(len(imgs))
                    instances.append(b)
                    ids.append(s)
                imgs.append(img)
                for name, got in frozen.items():
                    out = data.frozen(name, img_idx)
                    if out is not None:
                        got.append(out)
            qvec, qlens = pad_queries(vecs)
            targets = torch.tensor([union(b) for b in instances], dtype=torch.float32)
            plural = torch.tensor([is_plural(data.samples[s]) for s in ids])
            tokens, heat = (torch.from_numpy(np.stack(frozen[n])).float() if frozen[n] else None for n in ("tokens", "heat"))
            yield Batch(to_tensor(np.stack(imgs)), qvec, qlens, torch.tensor(owner), targets, ids, pad_instances(instances), plural, tokens, heat)
        if not augment:
            return
