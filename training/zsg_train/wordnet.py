"""Nouns from WordNet 3.0 as Debian's `wordnet-base` ships it: synonyms and hypernyms of an object
name, so a cut-out named "terrier" can be asked for as "the dog" or "the animal" and a phrase
naming something absent can be checked against everything a present object may be called."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "wordnet-base"
PACKAGE_VERSION = "1:3.0-37"
# Lexicographer files of the senses a visible object's name can have, in the order tried: animals,
# artifacts, food, natural objects, plants, then bodies and people ("mug" is a face and a dupe
# too). A caller can put one first (a food stamp's "banana" is the fruit, not the plant).
LEXFILES = ("05", "06", "13", "17", "20", "08", "18")
ANIMAL, ARTIFACT, FOOD, PLANT = "05", "06", "13", "20"
# The superordinate names a person points with ("the animal", "the fruit", "the tool"); a
# hypernym outside this list is too general ("the whole") or too odd ("the pome") to ask for.
POINTABLE = {
    "aircraft",
    "animal",
    "ape",
    "bag",
    "ball",
    "bear",
    "berry",
    "bicycle",
    "big cat",
    "bird",
    "boat",
    "bottle",
    "bowl",
    "box",
    "candle",
    "car",
    "cat",
    "cattle",
    "chair",
    "child",
    "citrus",
    "clothing",
    "coin",
    "container",
    "crustacean",
    "cup",
    "cutlery",
    "deer",
    "dog",
    "drum",
    "duck",
    "fish",
    "flag",
    "flower",
    "footwear",
    "frog",
    "fruit",
    "furniture",
    "garment",
    "goat",
    "guitar",
    "gun",
    "hand tool",
    "hat",
    "horse",
    "insect",
    "jar",
    "kitchen utensil",
    "knife",
    "lamp",
    "lizard",
    "mammal",
    "man",
    "monkey",
    "motor vehicle",
    "mushroom",
    "musical instrument",
    "nut",
    "parrot",
    "pen",
    "person",
    "plant",
    "pot",
    "reptile",
    "rodent",
    "sheep",
    "shellfish",
    "ship",
    "shoe",
    "snake",
    "spoon",
    "table",
    "tool",
    "toy",
    "tree",
    "truck",
    "utensil",
    "vegetable",
    "vehicle",
    "vessel",
    "weapon",
    "woman",
    "wrench",
    "writing implement",
}


def default_dir() -> Path:
    """Where the unpacked package's dictionary lives (`make cutouts` puts it there; ZSG_WORDNET_DIR overrides)."""
    env = os.environ.get("ZSG_WORDNET_DIR")
    if env:
        return Path(env)
    return Path.home() / ".cache" / "zsg-serve" / "wordnet-base" / "usr" / "share" / "wordnet"


@dataclass(frozen=True)
class Synset:
    """One noun sense: its lemmas (spaces, not underscores) and the offsets of its hypernyms."""

    offset: int
    lexfile: str
    lemmas: tuple[str, ...]
    hypernyms: tuple[int, ...]


class WordNet:
    """The noun part of WordNet, read once from `index.noun` and `data.noun`."""

    def __init__(self, directory: Path | None = None):
        d = directory or default_dir()
        if not (d / "index.noun").exists():
            raise FileNotFoundError(f"{d}: WordNet's index.noun is missing; run `make cutouts` (Debian {PACKAGE} {PACKAGE_VERSION}) or set ZSG_WORDNET_DIR")
        self._index: dict[str, list[int]] = {}
        for line in (d / "index.noun").read_text(encoding="latin-1").splitlines():
            if line.startswith(" "):
                continue
            f = line.split()
            n_ptr = int(f[3])
            senses = int(f[2])
            self._index[f[0]] = [int(x) for x in f[4 + n_ptr + 2 : 4 + n_ptr + 2 + senses]]
        self._data = (d / "data.noun").read_bytes()
        self._synsets: dict[int, Synset] = {}

    def synset(self, offset: int) -> Synset:
        """The synset at a byte offset of `data.noun` (parsed once)."""
        if offset in self._synsets:
            return self._synsets[offset]
        end = self._data.index(b"\n", offset)
        f = self._data[offset:end].decode("latin-1").split(" | ")[0].split()
        n = int(f[3], 16)
        lemmas = tuple(f[4 + 2 * i].replace("_", " ").lower() for i in range(n))
        k = 4 + 2 * n
        p = int(f[k])
        ptrs = [f[k + 1 + 4 * i : k + 5 + 4 * i] for i in range(p)]
        hyper = tuple(int(q[1]) for q in ptrs if q[0] in ("@", "@i") and q[2] == "n")
        self._synsets[offset] = Synset(offset, f[1], lemmas, hyper)
        return self._synsets[offset]

    def offsets(self, word: str) -> list[int]:
        """The offsets of every noun sense of `word`, most frequent first."""
        return self._index.get(word.lower().replace(" ", "_"), [])

    def lemmas(self) -> list[str]:
        """Every noun lemma of the index (spaces, not underscores)."""
        return [w.replace("_", " ") for w in self._index]

    def sense(self, word: str, prefer: str | None = None) -> Synset | None:
        """The sense of `word` that names a visible thing: the first of lexicographer file `prefer`,
        else the first of the earliest file in `LEXFILES`."""
        senses = [self.synset(off) for off in self.offsets(word)]
        for lex in ((prefer,) if prefer else ()) + LEXFILES:
            for s in senses:
                if s.lexfile == lex:
                    return s
        return None

    def synonyms(self, word: str, prefer: str | None = None) -> list[str]:
        """The other lemmas of the word's sense."""
        s = self.sense(word, prefer)
        return [w for w in s.lemmas if w != word.lower()] if s else []

    def hypernyms(self, word: str, prefer: str | None = None, depth: int = 12) -> list[str]:
        """The `POINTABLE` names among the ancestors of the word's sense, nearest first."""
        s = self.sense(word, prefer)
        if s is None:
            return []
        out: list[str] = []
        level, seen = list(s.hypernyms), set()
        for _ in range(depth):
            nxt: list[int] = []
            for off in level:
                if off in seen:
                    continue
                seen.add(off)
                h = self.synset(off)
                out += [w for w in h.lemmas if w in POINTABLE and w not in out and w != word.lower()]
                nxt += h.hypernyms
            level = nxt
        return out
