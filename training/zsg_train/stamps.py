"""Real object cut-outs: the photographic stamps of Debian's `tuxpaint-stamps-default`.

Each stamp is a PNG whose alpha channel is the object's mask, with a `.txt` beside it describing
it ("A red apple."). About half are photographs; the rest are drawings (`cartoon/` folders, flat
colour), which `photographic` tells apart by how many neighbouring pixels share one colour. A
stamp's name is the head noun of its description unless `cutout_names.json` says otherwise; its
colour is named only where its pixels say so clearly (`colour_name`). The package is GPL-2
(its `debian/copyright`): stamps are training data here, never committed or shipped.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .wordnet import ANIMAL, ARTIFACT, FOOD, PLANT, WordNet

PACKAGE = "tuxpaint-stamps-default"
PACKAGE_VERSION = "2022.06.04-1"
LICENCE = "GPL-2"
# A drawing repeats its neighbour's exact colour along most of a row; a photograph rarely does.
MAX_FLAT = 0.35
# Folders whose stamps are symbols, letters or scenes rather than objects.
_SKIP_TOP = ("symbols",)
_DETERMINERS = {
    "a",
    "an",
    "the",
    "two",
    "some",
    "another",
    "very",
    "small",
    "large",
    "big",
    "little",
    "ripe",
    "sweet",
    "old",
    "modern",
    "baby",
    "male",
    "female",
    "sliced",
    "sleeping",
    "sitting",
    "closed",
    "open",
    "lit",
    "colorful",
    "common",
}
_CONTAINERS = {"pair", "bunch", "head", "string", "plant", "quarter"}
_PREFER = {"animals": ANIMAL, "food": FOOD, "plants": PLANT, "household": ARTIFACT, "hobbies": ARTIFACT, "vehicles": ARTIFACT, "sports": ARTIFACT, "clothes": ARTIFACT}
# The synthetic generator's colour names (src/synth/catalog.rs) and their hue ranges in OpenCV's
# 0-180 hue; gray, black and white by saturation and value.
_HUES = [("red", 0, 8), ("orange", 8, 20), ("yellow", 20, 34), ("green", 34, 85), ("blue", 85, 130), ("purple", 130, 155), ("pink", 155, 170), ("red", 170, 181)]


def default_dir() -> Path:
    """Where the unpacked package's stamps live (`make cutouts` puts them there; ZSG_STAMPS_DIR overrides)."""
    env = os.environ.get("ZSG_STAMPS_DIR")
    if env:
        return Path(env)
    return Path.home() / ".cache" / "zsg-serve" / "tuxpaint-stamps" / "usr" / "share" / "tuxpaint" / "stamps"


@dataclass
class Cutout:
    """One photographic stamp: its pixels with mask, and what it may be called."""

    path: str
    name: str
    # The colour a person would name it by, or None where its pixels are mixed.
    colour: str | None
    # Other names of its WordNet sense and the superordinate names it may be pointed at with.
    synonyms: list[str] = field(default_factory=list)
    hypernyms: list[str] = field(default_factory=list)

    def names(self) -> set[str]:
        """Every name a query may use for it (an absent-object query must use none of them)."""
        return {self.name, *self.synonyms, *self.hypernyms}


def flat_share(rgba: np.ndarray) -> float:
    """Share of horizontally adjacent opaque pixel pairs with exactly the same colour."""
    opaque = rgba[..., 3] > 128
    pair = opaque[:, 1:] & opaque[:, :-1]
    same = (rgba[:, 1:, :3] == rgba[:, :-1, :3]).all(-1)
    return float(same[pair].mean()) if pair.any() else 1.0


def colour_name(rgba: np.ndarray, share: float = 0.6) -> str | None:
    """The colour that at least `share` of the opaque pixels have, if one does."""
    px = rgba[rgba[..., 3] > 128][:, :3]
    if len(px) < 50:
        return None
    hsv = cv2.cvtColor(px.reshape(-1, 1, 3).astype(np.uint8), cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.int32)
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    names = np.full(len(px), "", dtype=object)
    chroma = (s >= 90) & (v >= 60)
    for name, lo, hi in _HUES:
        names[chroma & (h >= lo) & (h < hi)] = name
    # Dark orange is what people call brown.
    names[chroma & (h >= 5) & (h < 25) & (v < 150)] = "brown"
    names[(v < 50)] = "black"
    names[(s < 40) & (v >= 200)] = "white"
    names[(s < 40) & (v >= 50) & (v < 200)] = "gray"
    values, counts = np.unique(names[names != ""], return_counts=True)
    if not len(values):
        return None
    best = int(counts.argmax())
    return str(values[best]) if counts[best] >= share * len(px) else None


def describe(text: str) -> str | None:
    """The head noun of a stamp's description ("A pair of closed scissors." -> "scissors")."""
    sentence = re.split(r"[.!;:—(]| is | means | to | with | from | at | that | called ", text)[0].lower()
    for s in sentence.split(","):
        s = re.sub(r"[“”\"'’]", " ", s).strip()
        if " of " in f" {s} ":
            head, rest = s.split(" of ", 1)
            s = rest if head.split() and head.split()[-1] in _CONTAINERS else head
        words = [w for w in s.split() if w not in _DETERMINERS]
        if words:
            return words[-1]
    return None


def load_rgba(path: Path) -> np.ndarray:
    """A stamp's pixels as RGBA uint8."""
    im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise ValueError(f"cannot read stamp {path}")
    if im.ndim == 2:
        im = cv2.cvtColor(im, cv2.COLOR_GRAY2BGRA)
    elif im.shape[2] == 3:
        im = cv2.cvtColor(im, cv2.COLOR_BGR2BGRA)
    return cv2.cvtColor(im, cv2.COLOR_BGRA2RGBA)


def catalogue(directory: Path | None = None, wordnet: WordNet | None = None, vocabulary: set[str] | None = None, common: set[str] | None = None) -> list[Cutout]:
    """Every photographic stamp with a name; names whose words are not all in `vocabulary` (the
    word vectors) are left out, and so are synonyms and hypernyms whose words are not all in
    `common` (everyday words: WordNet also lists "panthera tigris" for a tiger)."""
    root = directory or default_dir()
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: the stamps of Debian {PACKAGE} {PACKAGE_VERSION} are missing; run `make cutouts` (or set ZSG_STAMPS_DIR)")
    named = json.loads((Path(__file__).parent / "cutout_names.json").read_text())
    overrides = dict(named["names"])
    wn = wordnet or WordNet()
    known = (lambda n: all(w in vocabulary for w in n.split())) if vocabulary else (lambda n: True)
    everyday = (lambda n: all(w in common for w in n.split())) if common else known
    out = []
    for p in sorted(root.rglob("*.png")):
        rel = p.relative_to(root).as_posix()
        if rel.startswith(_SKIP_TOP) or "cartoon" in rel:
            continue
        rgba = load_rgba(p)
        if (rgba[..., 3] > 128).sum() < 200 or flat_share(rgba) > MAX_FLAT:
            continue
        folder = next((n for prefix, n in named["prefixes"].items() if rel.startswith(prefix)), None)
        if rel in overrides:
            name = overrides[rel]
        elif folder:
            name = folder
        else:
            txt = p.with_suffix(".txt")
            name = describe(txt.read_text(errors="ignore").splitlines()[0]) if txt.exists() and txt.read_text(errors="ignore").strip() else None
        if not name or not known(name):
            continue
        prefer = _PREFER.get(rel.split("/")[0])
        syn = [s for s in wn.synonyms(name, prefer) if everyday(s) and len(s.split()) <= 2]
        hyp = [h for h in wn.hypernyms(name, prefer) if everyday(h) and h != name]
        out.append(Cutout(rel, name, colour_name(rgba), syn, hyp))
    return out
