"""The noun lexicon of the composed route: which of the detector's COCO classes a word can name.

Built once from WordNet 3.0 (Debian `wordnet-base`) into the bundle's `lexicon.json`, which the
server reads (`src/compose/lexicon.rs`). Each COCO class is pinned to one WordNet sense; a noun
then maps to classes by how its senses relate to theirs, and the kind of relation travels with it
so the server can trust "eagle" (a kind of bird) more than "kiwi" (a sibling of the banana):

- `name`: the noun is one of the class sense's own lemmas ("bike" → bicycle, "sofa" → couch);
- `kind_of`: a sense of the noun lies below the class's ("eagle" → bird, "man" → person);
- `group`: a sense of the noun lies above a few classes' ("fruit" → banana, apple, orange);
- `sibling`: a sense of the noun shares its parent with a class's ("mug" → cup, both drinking
  vessels), recorded only when nothing closer maps.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from . import imagenet
from .coco import COCO_CLASSES
from .wordnet import PACKAGE, PACKAGE_VERSION, WordNet

# Each class's WordNet sense: (lemma, lexicographer file); the first sense of that lemma in that
# file. "03" is noun.Tops (person), "10" noun.communication (a traffic light is a signal there).
CLASS_SENSES: dict[str, tuple[str, str]] = {
    "person": ("person", "03"), "bicycle": ("bicycle", "06"), "car": ("car", "06"), "motorcycle": ("motorcycle", "06"),
    "airplane": ("airplane", "06"), "bus": ("bus", "06"), "train": ("train", "06"), "truck": ("truck", "06"),
    "boat": ("boat", "06"), "traffic light": ("traffic light", "10"), "fire hydrant": ("fire hydrant", "06"),
    "stop sign": ("street sign", "10"), "parking meter": ("parking meter", "06"), "bench": ("bench", "06"),
    "bird": ("bird", "05"), "cat": ("cat", "05"), "dog": ("dog", "05"), "horse": ("horse", "05"), "sheep": ("sheep", "05"),
    "cow": ("cow", "05"), "elephant": ("elephant", "05"), "bear": ("bear", "05"), "zebra": ("zebra", "05"),
    "giraffe": ("giraffe", "05"), "backpack": ("backpack", "06"), "umbrella": ("umbrella", "06"), "handbag": ("handbag", "06"),
    "tie": ("necktie", "06"), "suitcase": ("suitcase", "06"), "frisbee": ("frisbee", "06"), "skis": ("ski", "06"),
    "snowboard": ("snowboard", "06"), "sports ball": ("ball", "06"), "kite": ("kite", "06"), "baseball bat": ("baseball bat", "06"),
    "baseball glove": ("baseball glove", "06"), "skateboard": ("skateboard", "06"), "surfboard": ("surfboard", "06"),
    "tennis racket": ("tennis racket", "06"), "bottle": ("bottle", "06"), "wine glass": ("wineglass", "06"), "cup": ("cup", "06"),
    "fork": ("fork", "06"), "knife": ("knife", "06"), "spoon": ("spoon", "06"), "bowl": ("bowl", "06"), "banana": ("banana", "13"),
    "apple": ("apple", "13"), "sandwich": ("sandwich", "13"), "orange": ("orange", "13"), "broccoli": ("broccoli", "13"),
    "carrot": ("carrot", "13"), "hot dog": ("hot dog", "13"), "pizza": ("pizza", "13"), "donut": ("donut", "13"), "cake": ("cake", "13"),
    "chair": ("chair", "06"), "couch": ("couch", "06"), "potted plant": ("pot plant", "20"), "bed": ("bed", "06"),
    "dining table": ("dining table", "06"), "toilet": ("toilet", "06"), "tv": ("television receiver", "06"), "laptop": ("laptop", "06"),
    "mouse": ("mouse", "06"), "remote": ("remote control", "06"), "keyboard": ("computer keyboard", "06"),
    "cell phone": ("cellphone", "06"), "microwave": ("microwave", "06"), "oven": ("oven", "06"), "toaster": ("toaster", "06"),
    "sink": ("sink", "06"), "refrigerator": ("refrigerator", "06"), "book": ("book", "06"), "clock": ("clock", "06"),
    "vase": ("vase", "06"), "scissors": ("scissors", "06"), "teddy bear": ("teddy bear", "06"), "hair drier": ("hair drier", "06"),
    "toothbrush": ("toothbrush", "06"),
}  # fmt: skip
# Senses a visible object's name can have: noun.Tops (person), then the files `wordnet.LEXFILES` tries.
VISIBLE = ("03", "05", "06", "13", "17", "20", "08", "18")
# A noun above more classes than this names a category too broad to point with ("object", "artifact").
MAX_GROUP = 12
KINDS = ("name", "kind_of", "group", "sibling")
# A sibling counts only under a narrow parent: "citrus" (orange), not "container" (cups and bags).
MAX_SIBLING_PARENT = 3
# The files of senses that are people (noun.Tops holds person itself, noun.person the rest).
PEOPLE = ("03", "18")


@dataclass(frozen=True)
class Mapping:
    """One class a noun can name, and how."""

    cls: int
    kind: str
    # Hypernym steps between the noun's sense and the class's (0 for `name`).
    depth: int


def _class_sense(wn: WordNet, lemma: str, lexfile: str) -> int:
    for off in wn.offsets(lemma):
        if wn.synset(off).lexfile == lexfile:
            return off
    raise ValueError(f"WordNet has no sense of {lemma!r} in lexicographer file {lexfile}")


def _ancestors(wn: WordNet, off: int) -> dict[int, int]:
    """Every ancestor of a synset with its least number of steps (the synset itself at 0)."""
    out, level, d = {off: 0}, [off], 0
    while level:
        d += 1
        nxt = []
        for o in level:
            for h in wn.synset(o).hypernyms:
                if h not in out:
                    out[h] = d
                    nxt.append(h)
        level = nxt
    return out


def _sense_mappings(wn: WordNet, off: int, by_offset: dict[int, int], class_anc: dict[int, dict[int, int]], below: dict[int, set[int]], parents: dict[int, set[int]]) -> list[Mapping]:
    """The classes one sense names: itself or an ancestor a class (`name`, `kind_of`), else a few
    classes below it (`group`), else a class beside it under a narrow parent (`sibling`)."""
    found = [Mapping(by_offset[a], "name" if d == 0 else "kind_of", d) for a, d in _ancestors(wn, off).items() if a in by_offset]
    if not found and off in below and len(below[off]) <= MAX_GROUP:
        found = [Mapping(c, "group", class_anc[c][off]) for c in sorted(below[off])]
    if not found:
        mine = {p for p in wn.synset(off).hypernyms if len(below.get(p, ())) <= MAX_SIBLING_PARENT}
        found = [Mapping(c, "sibling", 2) for c, p in parents.items() if p & mine]
    return sorted(found, key=lambda m: (KINDS.index(m.kind), m.depth))


def visible_senses(wn: WordNet, lemma: str) -> list[int]:
    """A noun's senses that name something one can see, most frequent first: its senses as a
    person ("mug": a dupe, "whale": a big man) count only when most of its senses are people
    ("man", "astronaut")."""
    every = wn.offsets(lemma)
    people = sum(wn.synset(o).lexfile in PEOPLE for o in every)
    return [o for o in every if wn.synset(o).lexfile in VISIBLE and (2 * people > len(every) or wn.synset(o).lexfile not in PEOPLE)]


def _mappings(wn: WordNet, lemma: str, by_offset: dict[int, int], class_anc: dict[int, dict[int, int]], below: dict[int, set[int]], parents: dict[int, set[int]]) -> list[Mapping]:
    """A noun's classes from what it mostly means, its most frequent visible sense ("can" is a tin
    before it is a toilet, a "box" a container before it is a theatre's seat, a "wheel" a wheel
    before it is a bicycle), among its `visible_senses`. A later sense that is the very name of a
    class joins a first that is one ("bike": a bicycle and a motorcycle)."""
    senses = visible_senses(wn, lemma)
    if not senses:
        return []
    best = _sense_mappings(wn, senses[0], by_offset, class_anc, below, parents)
    if best and best[0].kind == "name":
        for off in senses[1:]:
            best += [m for m in _sense_mappings(wn, off, by_offset, class_anc, below, parents) if m.kind == "name" and m.cls not in {b.cls for b in best}]
    return best


def build(wn: WordNet) -> dict[str, list[Mapping]]:
    """Every WordNet noun lemma that maps to a class, with its mappings (closest kind only)."""
    senses = {name: _class_sense(wn, *CLASS_SENSES[name]) for name in COCO_CLASSES}
    by_offset = {off: COCO_CLASSES.index(name) for name, off in senses.items()}
    class_anc = {c: _ancestors(wn, off) for off, c in by_offset.items()}
    below: dict[int, set[int]] = {}
    for c, anc in class_anc.items():
        for a in anc:
            below.setdefault(a, set()).add(c)
    parents = {c: set(wn.synset(off).hypernyms) for off, c in by_offset.items()}
    out: dict[str, list[Mapping]] = {}
    for lemma in wn.lemmas():
        best = _mappings(wn, lemma, by_offset, class_anc, below, parents)
        if best:
            out[lemma] = best
    # The classes' own names and their words ("sports ball", "tv") name them whatever WordNet says.
    for c, name in enumerate(COCO_CLASSES):
        out[name] = [Mapping(c, "name", 0)]
    return out


def write(path: Path, wn: WordNet | None = None) -> int:
    """Writes `lexicon.json` (format zsg-lexicon 1) with its ImageNet part; returns how many
    nouns it holds."""
    wn = wn or WordNet()
    nouns = build(wn)
    pinned = {name: _class_sense(wn, *CLASS_SENSES[name]) for name in COCO_CLASSES}
    inet = imagenet.build(wn, pinned, lambda lemma: visible_senses(wn, lemma))
    doc = {
        "format": "zsg-lexicon",
        "format_version": 1,
        "source": f"WordNet 3.0 (Debian {PACKAGE} {PACKAGE_VERSION}) onto the detector's COCO classes",
        "classes": list(COCO_CLASSES),
        "kinds": list(KINDS),
        "nouns": {w: [[m.cls, KINDS.index(m.kind), m.depth] for m in ms] for w, ms in sorted(nouns.items())},
        "imagenet": {
            "source": f"{imagenet.SOURCE}; nouns onto them by WordNet hyponyms (training/zsg_train/imagenet.py)",
            "classes": imagenet.class_names(wn),
            "nouns": {w: [m.level, list(m.classes)] for w, m in inet.items()},
        },
    }
    path.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    return len(nouns)


def describe(nouns: dict[str, list[Mapping]], word: str) -> list[dict]:
    """A noun's mappings as readable rows (for tests and the README)."""
    return [dict(asdict(m), cls=COCO_CLASSES[m.cls]) for m in nouns.get(word, [])]
