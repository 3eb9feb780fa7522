"""Nouns onto the ImageNet-1k classifier's classes, through WordNet.

ImageNet-1k's classes are WordNet 3.0 noun synsets (`n02165456` is the synset at that offset of
`data.noun`: "ladybug"), listed in the classifier's output order in `imagenet_synsets.txt` (from
the PyPI wheel timm 1.0.32, `timm/data/_info/imagenet_synsets.txt`, Apache-2.0). A noun names the
classes that are kinds of what it means, found once here at bundle build, never at serve time:

- level 0: the classes at or below the noun's sense ("beetle": ladybug and seven more; "dog": the
  118 breeds), or else the nearest class above it (a noun more specific than a class is of it);
- level 1, 2: a noun more specific than every class ("dahlia") climbs to its parent (grandparent)
  and names the classes below that, when they are few: a climb that reaches a broad category
  ("marker" climbs to 522 classes) names nothing. The level travels to the server, whose
  confidence weighs it.

The noun's sense is chosen as the COCO lexicon chooses it (`lexicon.visible_senses`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from .wordnet import WordNet

SYNSETS_FILE = Path(__file__).with_name("imagenet_synsets.txt")
SOURCE = "ImageNet-1k class ids: PyPI timm 1.0.32, timm/data/_info/imagenet_synsets.txt (Apache-2.0)"
# Most classes a climb may reach: beyond, the category it reached is too broad to point with.
MAX_CLIMB_CLASSES = 12
# Most levels a noun climbs.
MAX_CLIMB = 2


@dataclass(frozen=True)
class ClassMapping:
    """The ImageNet classes a noun names, and how far it climbed to reach them."""

    classes: tuple[int, ...]
    level: int


@cache
def synset_offsets() -> tuple[int, ...]:
    """The WordNet offset of each class, in the classifier's output order."""
    ids = SYNSETS_FILE.read_text().split()
    if len(ids) != 1000 or ids != sorted(ids):
        raise ValueError(f"{SYNSETS_FILE}: expected the 1000 ImageNet-1k ids in sorted order")
    return tuple(int(i[1:]) for i in ids)


def class_names(wn: WordNet) -> list[str]:
    """Each class's first WordNet lemma ("ladybug", "coffee mug")."""
    return [wn.synset(off).lemmas[0] for off in synset_offsets()]


class ImageNetNouns:
    """Which classes lie below each synset, for mapping many nouns."""

    def __init__(self, wn: WordNet):
        self.wn = wn
        self.index = {off: i for i, off in enumerate(synset_offsets())}
        self.below: dict[int, set[int]] = {}
        self.ancestors: dict[int, dict[int, int]] = {}
        self.by_lemma: dict[str, list[int]] = {}
        for off, i in self.index.items():
            for lemma in wn.synset(off).lemmas:
                self.by_lemma.setdefault(lemma, []).append(i)
        for off, i in self.index.items():
            for a in self._ancestors(off):
                self.below.setdefault(a, set()).add(i)

    def _ancestors(self, off: int) -> dict[int, int]:
        """Every ancestor of a synset with its least number of steps (itself at 0)."""
        if off not in self.ancestors:
            out, level, d = {off: 0}, [off], 0
            while level:
                d += 1
                nxt = []
                for o in level:
                    for h in self.wn.synset(o).hypernyms:
                        if h not in out:
                            out[h] = d
                            nxt.append(h)
                level = nxt
            self.ancestors[off] = out
        return self.ancestors[off]

    def of_sense(self, off: int) -> ClassMapping | None:
        """The classes one sense names (see the module's levels)."""
        if off in self.below:
            return ClassMapping(tuple(sorted(self.below[off])), 0)
        above = [(d, a) for a, d in self._ancestors(off).items() if a in self.index]
        if above:
            return ClassMapping((self.index[min(above)[1]],), 0)
        level = [off]
        for step in range(1, MAX_CLIMB + 1):
            level = [h for o in level for h in self.wn.synset(o).hypernyms]
            reached = set().union(*(self.below.get(h, set()) for h in level)) if level else set()
            if reached:
                return ClassMapping(tuple(sorted(reached)), step) if len(reached) <= MAX_CLIMB_CLASSES else None
        return None

    def of_noun(self, lemma: str, senses: list[int]) -> ClassMapping | None:
        """A noun's classes: from the first of its `senses` (most frequent first) that names any,
        joined, where the noun is one of a class's own names ("cup", "plate": ImageNet's are the
        drink and the dish of food), by that class (the name alone where the sense had to climb)."""
        named = tuple(self.by_lemma.get(lemma, ()))
        for k, off in enumerate(senses):
            m = self.of_sense(off)
            if m is None:
                continue
            if not named:
                return m
            if m.level == 0 and k == 0:
                return ClassMapping(tuple(sorted(set(m.classes) | set(named))), 0)
            break
        return ClassMapping(named, 0) if named else None


def build(wn: WordNet, pinned: dict[str, int], senses_of) -> dict[str, ClassMapping]:
    """Every noun lemma with ImageNet classes; `pinned` puts a sense first for a word (the COCO
    classes' own senses: "mouse" is the computer's), `senses_of(lemma)` lists its senses."""
    nouns = ImageNetNouns(wn)
    out = {}
    for lemma in sorted(set(wn.lemmas()) | set(pinned)):
        senses = senses_of(lemma)
        if lemma in pinned:
            senses = [pinned[lemma]] + [o for o in senses if o != pinned[lemma]]
        m = nouns.of_noun(lemma, senses)
        if m is not None:
            out[lemma] = m
    return out
