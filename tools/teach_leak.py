"""Does teaching leak? Teach 1, 2, 5 and 10 nouns (one capture each, on validation photographs,
as `zsg eval --teach DIR --teach-ids` adds them) and ask for each taught noun on every photograph
of a half that shows none of them: each such query should be "not found"; and ask each again on
the photograph it was taught from, where it should be found. Prints, per count, how often a leak
query was found anyway (the acceptance of issue 52: at most 5 % at every count); `--out`
writes every answer as `zsg eval --out` does, one JSON object a line (with `taught`: the count).

    python tools/teach_leak.py [--half val|test] [--zsg target/release/zsg] [--out leak.jsonl]

The taught captures are fixed: ten nouns no detector class names, each on a photograph of its
own (the first k of them for a count of k). A photograph "shows" a noun when one of its labelled
present-object queries names it; the few it shows unlabelled are listed in `ALSO_SHOWN`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

REAL = Path(__file__).resolve().parent.parent / "tests" / "data" / "real_photos"
# (noun, the validation sample whose box teaches it), one photograph each.
TAUGHT = (
    ("pencil", "real-stuff-1"),
    ("whale", "real-rubberwhale-1"),
    ("eyeglasses", "real-grace_hopper-2"),
    ("flower pot", "real-aloe-1"),
    ("butterfly", "real-butterfly-1"),
    ("lens cap", "real-lens_cap-1"),
    ("rocket", "real-rocket-1"),
    ("squirrel", "real-squirrel-1"),
    ("monkey", "real-baboon-1"),
    ("quokka", "real-quokka-1"),
)
COUNTS = (1, 2, 5, 10)
# Photographs that show a taught noun though no query of theirs names it.
ALSO_SHOWN = {"flower pot": {"plant.jpg"}}


def photographs(half: Path) -> dict[str, tuple[dict, list[str]]]:
    """Each photograph of the half (its `image` path): one of its samples, and the queries of its present objects."""
    out: dict[str, tuple[dict, list[str]]] = {}
    for line in (half / "samples.jsonl").read_text().splitlines():
        s = json.loads(line)
        out.setdefault(s["image"], (s, []))
        if not s.get("absent"):
            out[s["image"]][1].append(s["query"])
    return out


def shows(image: str, queries: list[str], noun: str) -> bool:
    return any(q.endswith(" " + noun) or f" {noun} " in q for q in queries) or Path(image).name in ALSO_SHOWN.get(noun, set())


def leak_queries(half: Path, nouns: list[str]) -> list[dict]:
    """Absent-object samples: each noun asked on each photograph of the half that shows none of `nouns`."""
    rows = []
    for image, (sample, queries) in sorted(photographs(half).items()):
        if any(shows(image, queries, n) for n in nouns):
            continue
        for n in nouns:
            leak = {"id": f"leak-{Path(image).stem}-{n.replace(' ', '_')}", "query": f"the {n}", "absent": True, "boxes": [], "target_kind": "category", "needs": "category", "disambiguation": False}
            rows.append(sample | leak)
    return rows


def own_queries(nouns_ids: tuple[tuple[str, str], ...]) -> list[dict]:
    """The taught samples themselves (validation photographs), asked as "the NOUN"."""
    by_id = {s["id"]: s for s in map(json.loads, (REAL / "val" / "samples.jsonl").read_text().splitlines())}
    return [by_id[i] | {"id": f"own-{i}", "query": f"the {n}", "needs": "category", "target_kind": "category"} for n, i in nouns_ids]


def measure(zsg: str, half: Path, count: int) -> list[dict]:
    """The answers to the leak queries of the first `count` taught nouns, those nouns taught (and,
    on the validation half, to the taught objects asked on their own photographs)."""
    taught = TAUGHT[:count]
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        (data / "rgb").symlink_to(half / "rgb")
        samples = leak_queries(half, [n for n, _ in taught]) + (own_queries(taught) if half.name == "val" else [])
        (data / "samples.jsonl").write_text("".join(json.dumps(s) + "\n" for s in samples))
        out = data / "answers.jsonl"
        cmd = [zsg, "eval", "--data", str(data), "--teach", str(REAL / "val"), "--teach-ids", ",".join(i for _, i in taught), "--out", str(out)]
        subprocess.run(cmd, check=True, capture_output=True)
        return [json.loads(line) | {"taught": count} for line in out.read_text().splitlines()]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--half", default="val", choices=("val", "test"))
    ap.add_argument("--zsg", default="target/release/zsg")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    rows = []
    for count in COUNTS:
        answers = measure(a.zsg, REAL / a.half, count)
        rows += answers
        leaks = [r for r in answers if r["id"].startswith("leak-")]
        own = [r for r in answers if r["id"].startswith("own-")]
        found = [r for r in leaks if r["found"]]
        worst = sorted(found, key=lambda r: -r["confidence"])[:3]
        print(
            f"{count:2d} taught: {len(found)} of {len(leaks)} leak queries found ({100 * len(found) / max(1, len(leaks)):.1f} %)"
            + "".join(f"; {r['query']} on {r['id'].split('-')[1]} at {r['confidence']:.2f}" for r in worst)
            + (f"; on their own photographs {sum(r['right'] for r in own)} of {len(own)} found right, {sum(r['found'] and not r['right'] for r in own)} wrong" if own else "")
        )
    if a.out:
        a.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
