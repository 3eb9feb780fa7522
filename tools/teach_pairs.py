"""One capture, another photograph: for every noun outside the detector's classes that the
real-photo set shows on two or more photographs, teach its object on one photograph (as one
capture would) and ask for it on each other, through `zsg eval --teach ... --ids ...` on a
fresh server core each time. Prints one line per pair and the totals; `--out` writes them as JSON.

    python tools/teach_pairs.py [--zsg target/release/zsg] [--out pairs.json]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import tempfile
from collections import defaultdict
from pathlib import Path

REAL = Path(__file__).resolve().parent.parent / "tests" / "data" / "real_photos"
# Nouns outside COCO's classes that the set shows on two or more photographs ("cap": a woman's cap
# and a lens cap are not the same kind of thing, so it is left out).
NOUNS = ("box", "building", "coin", "flag", "plant", "flower pot", "sign", "wheel")
PLURAL = {"coins": "coin", "boxes": "box", "signs": "sign", "buildings": "building"}


def noun_of(query: str) -> str | None:
    q = re.sub(r"^the ", "", query)
    q = re.split(r" (?:on|in|at|left|right|next|with|to)\b", q)[0]
    words = q.split()
    words[-1] = PLURAL.get(words[-1], words[-1])
    for n in NOUNS:
        if " ".join(words).endswith(n):
            return n
    return None


def samples() -> dict[str, list[tuple[Path, dict]]]:
    by: dict[str, list[tuple[Path, dict]]] = defaultdict(list)
    for half in ("val", "test"):
        for line in (REAL / half / "samples.jsonl").read_text().splitlines():
            s = json.loads(line)
            n = noun_of(s["query"])
            if n and not s.get("absent"):
                by[n].append((REAL / half, s))
    return by


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--zsg", default="target/release/zsg")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    rows = []
    for noun, group in sorted(samples().items()):
        for dir_a, taught in group:
            for dir_b, asked in group:
                if (dir_a, taught["image"]) == (dir_b, asked["image"]):
                    continue
                with tempfile.NamedTemporaryFile(suffix=".jsonl") as out:
                    cmd = [a.zsg, "eval", "--data", str(dir_b), "--ids", asked["id"], "--teach", str(dir_a), "--teach-ids", taught["id"], "--out", out.name]
                    subprocess.run(cmd, check=True, capture_output=True)
                    r = json.loads(Path(out.name).read_text())
                rows.append(
                    {
                        "noun": noun,
                        "taught": taught["id"],
                        "asked": asked["id"],
                        "query": asked["query"],
                        "route": r["route"],
                        "found": r["found"],
                        "right": r["right"],
                        "right_any": r["right_any"],
                        "iou": r["iou"],
                        "confidence": r["confidence"],
                        "candidates": r["candidates"],
                    }
                )
                x = rows[-1]
                print(f"{noun:10s} {x['taught']:22s} -> {x['asked']:22s} {x['route']:12s} found={x['found']!s:5s} right={x['right']!s:5s} iou={x['iou']:.2f} conf={x['confidence']:.2f}")
    nouns_right = sorted({r["noun"] for r in rows if r["right"]})
    nouns_any = sorted({r["noun"] for r in rows if r["right_any"]})
    print(
        f"{len(rows)} pairs: {sum(r['right'] for r in rows)} found and right, {sum(r['found'] and not r['right'] for r in rows)} found and wrong, {sum(r['right_any'] for r in rows)} with the best box on the object"
    )
    print(f"nouns found right on another photograph after one capture: {len(nouns_right)} {nouns_right}; best box on it: {len(nouns_any)} {nouns_any}")
    if a.out:
        a.out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
