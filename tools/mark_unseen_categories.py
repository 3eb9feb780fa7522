"""Marks the real-photo queries whose category neither a render nor a cut-out shows (`unseen`).

A category is shown when the renderer draws it (with the names a person also uses for it) or a
Tux Paint cut-out is named by it (its name, WordNet synonyms, superordinate names), as the
composites call them. The category of a query is its noun phrase without colour and position
words ("the man in the white coat" -> "man"); a compound counts as shown only as a whole
("licence plate" is not a plate). Run with the training venv after `make cutouts`:

    PYTHONPATH=training $(make -s train-python) tools/mark_unseen_categories.py [--write]
"""

import json
import re
import sys
from pathlib import Path

from zsg_train.composite import COMMON_WORDS, NameBook
from zsg_train.stamps import catalogue, default_dir
from zsg_train.wordnet import WordNet
from zsg_train.words import _glove

ROOT = Path(__file__).resolve().parent.parent
glove = _glove()[0]
vocab = set(glove)
wn = WordNet()
cuts = catalogue(default_dir(), wn, vocab, set(glove[:COMMON_WORDS]))
book = NameBook(wn, vocab)
render = ["bowl", "cap", "cereal box", "coffee mug", "flashlight", "soda can", "bottle", "box", "ball", "glass", "plate", "book", "apple", "banana", "marker", "can", "sponge", "lemon"]
seen = set()
for c in cuts:
    seen |= c.names()
for r in render:
    seen |= book.render_names(r)
# The renderer's held-out synonyms name rendered objects too.
seen |= {"cup", "hat", "torch", "flask", "carton", "dish", "pen", "tin"}
COL = {"red", "green", "blue", "yellow", "orange", "purple", "pink", "white", "black", "brown", "gray", "grey", "silver", "bald"}


def noun(q):
    q = q.lower()
    q = re.sub(r"^(the )", "", q)
    q = re.split(r" on the | in the | left of | right of | next to | beside | at the ", q)[0]
    w = [x for x in q.split() if x not in COL and x not in ("leftmost", "rightmost", "topmost")]
    return " ".join(w)


def singular(n):
    if n in seen:
        return n
    for end, rep in (("ies", "y"), ("es", ""), ("s", "")):
        if n.endswith(end) and n[: -len(end)] + rep in seen:
            return n[: -len(end)] + rep
    return n


# A name a cut-out carries only as a WordNet synonym of something else ("lid" for a hat) shows
# nothing of the thing; "coffee cup" is the renderer's coffee mug.
NOT_SHOWN = {"lid"}
SHOWN = {"coffee cup"}
for split in ("val", "test"):
    p = ROOT / f"tests/data/real_photos/{split}/samples.jsonl"
    rows = [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
    for r in rows:
        if r.get("absent") or not r["boxes"]:
            r.pop("unseen", None)
            continue
        n = singular(noun(r["query"]) or r["query"].split()[-1])
        u = n not in SHOWN and (n in NOT_SHOWN or n not in seen)
        r["unseen"] = u
        print(split, "UNSEEN" if u else "seen  ", "|", r["query"], "|", n)
    if "--write" in sys.argv:
        p.write_text("".join(json.dumps(r) + "\n" for r in rows))
