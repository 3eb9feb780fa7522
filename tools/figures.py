"""Every figure the READMEs give about the default bundle, measured by running that bundle as the
server answers (`zsg eval`, `zsg ground`) and written into the marked blocks of README.md and
models/zsg-lite-synth/README.md (`<!-- figures:NAME -->` … `<!-- /figures -->`), into the
measurements file models/zsg-lite-synth/eval/figures.json, and into the manifest's provenance.

  python tools/figures.py --write   # measure (whole sets, minutes) and rewrite blocks, file and provenance
  python tools/figures.py --check   # what the test command runs: the blocks are what the file
                                    # says, and a fresh run agrees with the file within noise

The check measures the real-photo halves and the README's examples whole, and the synthetic sets
on their first scenes: a rate there must lie within three binomial standard deviations of the
whole set's committed rate.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUNDLE = ROOT / "models" / "zsg-lite-synth"
ZSG = ROOT / "target" / "release" / "zsg"
FIGURES = BUNDLE / "eval" / "figures.json"
DOCS = [ROOT / "README.md", BUNDLE / "README.md"]
TRAINED = "desk,kitchen,meeting-room,small-table"
# The held-out synthetic test sets (seeds never used in training), as `zsg synth` arguments.
SYNTHETIC = {
    "natural": ["--scenes", "340", "--seed", "3000", "--styles", TRAINED, "--disambiguation", "0.2", "--split", "test", "--synonym-twins", "0.3"],
    "disambiguation": ["--scenes", "340", "--seed", "3100", "--styles", TRAINED, "--disambiguation", "0.5", "--split", "test"],
    "absent": ["--scenes", "300", "--seed", "3900", "--styles", TRAINED, "--disambiguation", "0.2", "--split", "test", "--absent", "1"],
}
# The check's share of each synthetic set: its first scenes (a scene depends on its seed and index only).
CHECK_SCENES = 40
# The README's worked example: a rendered scene and the phrases asked of it.
EXAMPLE_SCENE = ["--scenes", "1", "--seed", "7"]
EXAMPLE_QUERIES = ["the blue flashlight", "the bowl", "the red mug", "the apples"]
# CPU flags that give ONNX Runtime's int8 products (uint8 x int8) an instruction of their own.
# Without them (AVX2, AVX-512 BW) each pair of products is summed into 16 bits first, which
# saturates: the int8 network's answers differ between the two kinds of CPU by more than noise.
EXACT_INT8_FLAGS = {"avx512_vnni", "avx_vnni", "amx_int8"}


@dataclass
class Rates:
    """A labelled set answered as the server answers it."""

    present: int
    right_found: int
    right_any: int
    found: int
    wrong_found: int
    absent: int
    absent_not_found: int

    @staticmethod
    def of(rows: list[dict]) -> Rates:
        present = [r for r in rows if not r["absent"]]
        absent = [r for r in rows if r["absent"]]
        found = [r for r in rows if r["found"]]
        return Rates(
            present=len(present),
            right_found=sum(r["found"] and r["right"] for r in present),
            right_any=sum(r["right_any"] for r in present),
            found=len(found),
            wrong_found=sum(not r["right"] for r in found),
            absent=len(absent),
            absent_not_found=sum(not r["found"] for r in absent),
        )


# Bins of the reliability table: confidence against how often the answer's box is right.
BINS = 5


def reliability(rows: list[dict]) -> dict:
    """Each query's confidence against whether its best box is the object (never, for an absent
    one), in `BINS` equal bins of confidence: the count, mean confidence and right answers of
    each, and the expected calibration error (the bins' gaps weighed by their counts)."""
    bins = [{"n": 0, "confidence": 0.0, "right": 0} for _ in range(BINS)]
    for r in rows:
        b = bins[min(int(r["confidence"] * BINS), BINS - 1)]
        b["n"] += 1
        b["confidence"] += r["confidence"]
        b["right"] += bool(not r["absent"] and r["right_any"])
    ece = sum(abs(b["confidence"] - b["right"]) for b in bins) / max(1, len(rows))
    for b in bins:
        b["confidence"] = round(b["confidence"] / b["n"], 3) if b["n"] else 0.0
    return {"bins": bins, "ece": round(ece, 3)}


def zsg(*args: str | Path, bundle: Path = BUNDLE) -> str:
    """Runs the project's binary on `bundle`; its standard output."""
    env = dict(os.environ, ZSG_MODEL=str(bundle))
    return subprocess.run([str(ZSG), *map(str, args)], check=True, capture_output=True, text=True, env=env, cwd=ROOT).stdout


def answers(data: Path, bundle: Path = BUNDLE) -> list[dict]:
    """Each query of a labelled set as `zsg eval` answers it."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "answers.jsonl"
        zsg("eval", "--data", data, "--out", out, bundle=bundle)
        return [json.loads(line) for line in out.read_text().splitlines()]


def network_alone(tmp: Path) -> Path:
    """The bundle without its composed route: what answered photographs before it."""
    alone = tmp / "network-alone"
    alone.mkdir()
    for f in BUNDLE.iterdir():
        if f.is_file():
            (alone / f.name).symlink_to(f)
    (alone / "manifest.json").unlink()
    m = json.loads((BUNDLE / "manifest.json").read_text())
    m.pop("composed")
    (alone / "manifest.json").write_text(json.dumps(m))
    return alone


def example(tmp: Path) -> dict:
    """The README's worked example: each phrase's answer at the bundle's threshold, and its best box at any."""
    scene = tmp / "example"
    zsg("synth", "--out", scene, *EXAMPLE_SCENE)
    out = {}
    for q in EXAMPLE_QUERIES:
        image = scene / "rgb" / "000000.png"
        served = json.loads(zsg("ground", "--image", image, "--query", q))
        best = json.loads(zsg("ground", "--image", image, "--query", q, "--min-confidence", "0"))
        out[q] = {"served": served, "best": best["boxes"][0]}
    return out


def int8_kernels(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """Which of ONNX Runtime's int8 product kernels this CPU runs: "vnni" or "avx2" (saturating)."""
    flags = set(next((line.split(":", 1)[1].split() for line in cpuinfo.read_text().splitlines() if line.startswith("flags")), []))
    return "vnni" if flags & EXACT_INT8_FLAGS else "avx2"


def measure(whole: bool) -> dict:
    """Every figure: the synthetic sets whole, or (`whole` false) their first scenes."""
    real = ROOT / "tests" / "data" / "real_photos"
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        test = answers(real / "test")
        val = answers(real / "val")
        routes = sorted({r["route"] for r in test})
        got = {
            "real_val": asdict(Rates.of(val)),
            "real_test": asdict(Rates.of(test)),
            "reliability": {"val": reliability(val), "test": reliability(test)},
            "real_test_routes": {route: asdict(Rates.of([r for r in test if r["route"] == route])) for route in routes},
            "real_test_network_alone": asdict(Rates.of(answers(real / "test", network_alone(tmp)))),
            "example": example(tmp),
            "int8_kernels": int8_kernels(),
            "synthetic_scenes": {},
        }
        for name, args in SYNTHETIC.items():
            scenes = args[args.index("--scenes") + 1] if whole else str(CHECK_SCENES)
            data = tmp / name
            zsg("synth", "--out", data, *args[:1], scenes, *args[2:])
            rows = answers(data)
            got[name] = asdict(Rates.of(rows))
            got["synthetic_scenes"][name] = int(scenes)
            if name == "natural":
                # The held-out-synonym twins ask for a seen object by a word never trained on.
                got["natural_without_twins"] = asdict(Rates.of([r for r in rows if not r["id"].endswith("_syn")]))
    return got


def pct(n: int, d: int) -> str:
    return f"{100 * n / d:.1f} %" if d else "–"


def threshold() -> float:
    return json.loads((BUNDLE / "manifest.json").read_text())["boxes"]["confidence"]["min_confidence"]


def blocks(f: dict) -> dict[str, str]:
    """The text of every marked block, from the measurements `f`."""
    ex = f["example"]
    flash, bowl, mug, apples = (ex[q] for q in EXAMPLE_QUERIES)
    served = dict(flash["served"])
    timing = served.pop("timing_ms")
    head = json.dumps({k: served[k] for k in ("query", "tokens", "unknown_words", "image")}, separators=(",", ":"))[:-1]
    boxes = json.dumps({k: served[k] for k in ("boxes",)}, separators=(",", ":"))[1:-1]
    rest = json.dumps({k: served[k] for k in ("found", "best_confidence", "model", "route", "render_probability", "batch_size") if k in served}, separators=(",", ":"))[1:-1]
    timing = json.dumps({"timing_ms": timing, **{k: served[k] for k in ("warnings",) if k in served}}, separators=(",", ":"))[1:]
    objects = apples["served"]["boxes"][0].get("objects", []) if apples["served"]["boxes"] else []
    lo, hi = (min(o["score"] for o in objects), max(o["score"] for o in objects)) if objects else (0, 0)
    m = mug["best"]
    t = threshold()
    try_it = f"""```json
{head},
 {boxes},
 {rest},
 {timing}
```

(That answer is real — `tools/figures.py` asked `zsg ground` for it on the bundle as committed and
wrote it here; its timings are that run's, on whatever machine ran it, and vary: those of an idle
machine are in the performance table.)
`confidence` is the probability that the answer is right, calibrated on validation data; under
the model's threshold ({t:.2f}) the answer is "not found": `query="the bowl"` (there is no bowl)
gives `"boxes":[],"found":{json.dumps(bowl["served"]["found"])},"best_confidence":{bowl["served"]["best_confidence"]}` (`best_confidence` is there
whatever filtered the boxes, `min_score` too). The threshold costs a few right answers: "the
red mug" at the back left comes back `found: {json.dumps(mug["served"]["found"])}` at {m["confidence"]:.2f} confident; `-F min_confidence=0` returns
its box ({m["x1"]:.1f}, {m["y1"]:.1f}, {m["x2"]:.1f}, {m["y2"]:.1f}), score {m["score"]:.3f}. Ask for `query="the apples"` and the
first box is the box around all of them, with `objects` listing each one's box and score: there,
{len(objects)} objects at {lo:.2f}–{hi:.2f}, confidence {apples["served"]["best_confidence"]:.2f}."""

    v, s, a = f["real_val"], f["real_test"], f["real_test_network_alone"]

    def row(label: str, r: dict) -> str:
        return f"| {label} | {pct(r['right_found'], r['present'])} ({r['right_found']}) | {pct(r['wrong_found'], r['found'])} ({r['wrong_found']} of {r['found']}) | {pct(r['absent_not_found'], r['absent'])} ({r['absent_not_found']} of {r['absent']}) |"

    routes = f["real_test_routes"]
    dc, inet, nn, un = (routes.get(k, asdict(Rates(0, 0, 0, 0, 0, 0, 0))) for k in ("detector_class", "imagenet_class", "nearest_noun", "unknown_noun"))
    real = "\n".join(
        [
            '| real photographs | right and found | wrong among found | absent answered "not found" |',
            "|---|---|---|---|",
            row(f"validation half ({v['present']} present, {v['absent']} absent; chose the threshold)", v),
            row(f"test half ({s['present']} present, {s['absent']} absent)", s),
            row("test half, the ZSG network alone (the bundle before the composed route)", a),
            "",
            f"Where the lexicon maps the noun to a COCO class ({dc['present']} of the test half's present objects), the",
            f"composed route finds {dc['right_found']} and has the right box for {dc['right_any']} at any confidence; the nearest class",
            f"names found {nn['right_found']} of {nn['present']}, the ImageNet classifier {inet['right_found']} of {inet['present']} (the box right at any",
            f'confidence for {inet["right_any"]}; {inet["absent_not_found"]} of its {inet["absent"]} absent objects "not found"), and for {un["present"]} no part knows the noun.',
        ]
    )
    n, nt, d, ab = f["natural"], f["natural_without_twins"], f["disambiguation"], f["absent"]
    model_table = "\n".join(
        [
            "| held-out test set (as the server answers: the bundle's threshold) | right and found | accuracy@0.5, any confidence |",
            "|---|---|---|",
            f"| synthetic scenes, natural mix ({nt['present']} queries; seed 3000) | {pct(nt['right_found'], nt['present'])} | {pct(nt['right_any'], nt['present'])} |",
            f"| the same with its {n['present'] - nt['present']} held-out-synonym twins ({n['present']}) | {pct(n['right_found'], n['present'])} | {pct(n['right_any'], n['present'])} |",
            f"| synthetic, telling same-category objects apart ({d['present']}; seed 3100) | {pct(d['right_found'], d['present'])} | {pct(d['right_any'], d['present'])} |",
            f"| **real photographs** (`tests/data/real_photos`, test half, {s['present']}) | **{pct(s['right_found'], s['present'])}** | {pct(s['right_any'], s['present'])} |",
            f'| synthetic absent-object queries answered "not found" ({ab["absent"]}; seed 3900) | {pct(ab["absent_not_found"], ab["absent"])} | |',
        ]
    )
    sheet = f"{s['right_found'] + s['absent_not_found']} of its {s['present'] + s['absent']} queries right ({s['right_found']} of {s['present']} present objects, {s['absent_not_found']} of {s['absent']}\nabsent ones)"

    def full(label: str, r: dict) -> str:
        na = pct(r["absent_not_found"], r["absent"]) if r["absent"] else "—"
        return f"| {label} | {pct(r['right_found'], r['present'])} | {pct(r['right_any'], r['present'])} | {pct(r['wrong_found'], r['found'])} | {na} |"

    routes_table = "\n".join(
        [
            '| set | right and found | accuracy@0.5 (any confidence) | wrong among found | absent "not found" |',
            "|---|---|---|---|---|",
            full(f"real photos, validation ({v['present']} + {v['absent']} absent)", v),
            full(f"real photos, test ({s['present']} + {s['absent']} absent)", s),
            full("the same test half, ZSG network alone", a),
            full(f"synthetic natural mix, seed 3000 ({n['present']} with the {n['present'] - nt['present']} held-out-synonym twins)", n),
            full(f"synthetic disambiguation, seed 3100 ({d['present']})", d),
            full(f"synthetic absent-object, seed 3900 ({ab['present']} + {ab['absent']} absent)", ab),
        ]
    )
    rel = f["reliability"]
    lines = ["| confidence | validation: answers | mean confidence | right | test: answers | mean confidence | right |", "|---|---|---|---|---|---|---|"]
    for k, (bv, bt) in enumerate(zip(rel["val"]["bins"], rel["test"]["bins"])):
        cells = [f"{b['n']} | {b['confidence']:.2f} | {pct(b['right'], b['n'])}" if b["n"] else "0 | – | –" for b in (bv, bt)]
        lines.append(f"| {k / BINS:.1f}–{(k + 1) / BINS:.1f} | {cells[0]} | {cells[1]} |")
    lines.append("")
    lines.append(f"Expected calibration error ({BINS} bins, every query of the half): validation {rel['val']['ece']:.3f}, test {rel['test']['ece']:.3f}.")
    reliability_table = "\n".join(lines)
    return {"try-it": try_it, "real-photos": real, "default-model": model_table, "sheet": sheet, "routes": routes_table, "reliability": reliability_table}


MARK = re.compile(r"<!-- figures:([a-z-]+) -->\n?(.*?)\n?<!-- /figures -->", re.S)


def rewrite(text: str, new: dict[str, str]) -> str:
    return MARK.sub(lambda m: f"<!-- figures:{m[1]} -->\n{new[m[1]]}\n<!-- /figures -->", text)


def agree(committed: dict, fresh: dict) -> list[str]:
    """Where a fresh run and the committed measurements disagree beyond noise."""
    bad = []
    # The int8 network's answers differ with the CPU's int8 kernels (`int8_kernels`; the model
    # README says by how much): on a CPU of the kind the figures were measured on, a query may
    # cross a threshold; on the other kind its figures are compared loosely and its example boxes
    # not at all. The composed route's figures (a float detector) are compared as tightly everywhere.
    same = same_kernels(committed, fresh)
    for key in ("real_val", "real_test", "real_test_network_alone"):
        for field, want in committed[key].items():
            if abs(fresh[key][field] - want) > (1 if same or key != "real_test_network_alone" else 3):
                bad.append(f"{key}.{field}: committed {want}, fresh {fresh[key][field]}")
    for half in ("val", "test"):
        c, g = committed["reliability"][half]["ece"], fresh["reliability"][half]["ece"]
        if abs(c - g) > 0.02:
            bad.append(f"reliability.{half}.ece: committed {c}, fresh {g}")
    for q in EXAMPLE_QUERIES:
        c, g = committed["example"][q], fresh["example"][q]
        if c["served"]["found"] != g["served"]["found"] and abs(c["best"]["confidence"] - threshold()) > (0.02 if same else 0.15):
            bad.append(f"example {q!r}: found {c['served']['found']} committed, {g['served']['found']} now")
        if not same:
            continue
        for k in ("x1", "y1", "x2", "y2"):
            if abs(c["best"][k] - g["best"][k]) > 2:
                bad.append(f"example {q!r}: box {k} committed {c['best'][k]:.1f}, now {g['best'][k]:.1f}")
        for k in ("score", "confidence"):
            if abs(c["best"][k] - g["best"][k]) > 0.02:
                bad.append(f"example {q!r}: {k} committed {c['best'][k]:.3f}, now {g['best'][k]:.3f}")
    for name in SYNTHETIC:
        c, g = committed[name], fresh[name]
        for num, den in (("right_found", "present"), ("right_any", "present"), ("absent_not_found", "absent")):
            if not g[den]:
                continue
            p, q = c[num] / c[den], g[num] / g[den]
            sd = math.sqrt(max(p * (1 - p), 1 / g[den]) / g[den])
            if abs(p - q) > 3 * sd:
                bad.append(f"{name}.{num}: committed {p:.3f} on the whole set, {q:.3f} on its first {fresh['synthetic_scenes'][name]} scenes (3 sd = {3 * sd:.3f})")
    return bad


def same_kernels(committed: dict, fresh: dict) -> bool:
    """Whether the fresh run's CPU has the int8 kernels the committed figures were measured with."""
    return committed["int8_kernels"] == fresh["int8_kernels"]


def shown(path: Path) -> str:
    """A path as a message names it: from the repository's root where it lies there."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def check() -> list[str]:
    """Every disagreement between the committed text, the committed measurements and a fresh run."""
    committed = json.loads(FIGURES.read_text())
    want = blocks(committed)
    bad = []
    for doc in DOCS:
        text = doc.read_text()
        names = [m[1] for m in MARK.finditer(text)]
        for name in names:
            if name not in want:
                bad.append(f"{shown(doc)}: no figures named {name!r}")
        if rewrite(text, {k: want.get(k, "") for k in names}) != text:
            bad.append(f"{shown(doc)}: a figures block is not what {shown(FIGURES)} says (run tools/figures.py --write)")
    m = json.loads((BUNDLE / "manifest.json").read_text())
    s = committed["real_test"]
    if m["provenance"]["test_accuracy_at_0.5"].get("real_photos_test_overall") != round(s["right_found"] / s["present"], 4):
        bad.append("manifest provenance: real_photos_test_overall is not the committed right-and-found rate")
    return bad + agree(committed, measure(whole=False))


def write() -> None:
    m = json.loads((BUNDLE / "manifest.json").read_text())
    fresh = measure(whole=True)
    s = fresh["real_test"]
    acc = m["provenance"]["test_accuracy_at_0.5"]
    acc["real_photos_test_overall"] = round(s["right_found"] / s["present"], 4)
    acc["real_photos"] = "tests/data/real_photos/test as served (composed route, the bundle's threshold): right and found; eval/figures.json has every count (tools/figures.py)"
    (BUNDLE / "manifest.json").write_text(json.dumps(m, indent=2) + "\n")
    # The worked example names the bundle's version, which the manifest just changed.
    with tempfile.TemporaryDirectory() as t:
        fresh["example"] = example(Path(t))
    FIGURES.write_text(json.dumps(fresh, indent=1) + "\n")
    new = blocks(fresh)
    for doc in DOCS:
        doc.write_text(rewrite(doc.read_text(), new))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true")
    mode.add_argument("--check", action="store_true")
    args = ap.parse_args()
    if not ZSG.exists():
        sys.exit(f"{ZSG} is missing: build it first (make build)")
    if args.write:
        write()
        return
    bad = check()
    for b in bad:
        print(b, file=sys.stderr)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
