"""The composed route's parts: the detector graph and the lexicon the default bundle ships are
what the pinned packages make, the lexicon maps nouns as people use them, the frame gate and the
calibration compute what they say, and a fine-tuned bundle keeps the route."""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, ZSG
from zsg_train.calibrate_composed import Candidate, confidence, rescale, threshold
from zsg_train.calibrate_composed import fit as fit_confidence
from zsg_train.coco import COCO_CLASSES
from zsg_train.detector import decode, export
from zsg_train.fewshot import carry_composed
from zsg_train.gate import Gate, fit
from zsg_train.lexicon import build, describe
from zsg_train.wordnet import WordNet

BUNDLE = ROOT / "models" / "zsg-lite-synth"
COMPOSED = json.loads((BUNDLE / "manifest.json").read_text())["composed"]


@pytest.fixture(scope="module")
def nouns():
    return build(WordNet())


def classes(nouns, word: str) -> list[tuple[str, str]]:
    return [(r["cls"], r["kind"]) for r in describe(nouns, word)]


def test_the_committed_lexicon_is_what_wordnet_makes(nouns) -> None:
    committed = json.loads((BUNDLE / COMPOSED["lexicon"]).read_text())
    assert committed["classes"] == list(COCO_CLASSES)
    fresh = {w: [[m.cls, committed["kinds"].index(m.kind), m.depth] for m in ms] for w, ms in nouns.items()}
    assert committed["nouns"] == fresh


def test_nouns_map_onto_classes_as_people_use_them(nouns) -> None:
    assert classes(nouns, "eagle") == [("bird", "kind_of")]
    assert set(classes(nouns, "bike")) == {("bicycle", "name"), ("motorcycle", "name")}
    assert {c for c, k in classes(nouns, "fruit")} == {"banana", "apple", "orange"} and {k for _, k in classes(nouns, "fruit")} == {"group"}
    for person in ("man", "woman", "astronaut", "football player", "child"):
        assert classes(nouns, person)[0] == ("person", "kind_of"), person
    # A word is what it mostly means: a mug is not a dupe, a whale not a big man, a can not a toilet.
    assert ("person", "kind_of") not in classes(nouns, "mug")
    assert classes(nouns, "whale") == []
    assert ("toilet", "name") not in classes(nouns, "can")
    # The classes' own names, with the words WordNet lacks.
    assert classes(nouns, "sports ball") == [("sports ball", "name")] and classes(nouns, "tv") == [("tv", "name")]


def test_the_committed_detector_is_what_the_npm_package_makes(tmp_path) -> None:
    """Exported again from the package, it computes what the committed graph computes (byte for
    byte on the machine that made it; constant folding may round differently on another CPU)."""
    import onnxruntime as ort

    out = tmp_path / "detector.onnx"
    digest = export(out, COMPOSED["detector_size"])
    committed = BUNDLE / COMPOSED["detector"]
    if digest == hashlib.sha256(committed.read_bytes()).hexdigest():
        return
    s = COMPOSED["detector_size"]
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, s, s)).astype(np.float32)
    fresh, ours = (ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]).run(None, {"image": x}) for p in (out, committed))
    for a, b in zip(fresh, ours):
        assert np.abs(a - b).max() <= 1e-3 * max(1.0, np.abs(b).max())


def test_peaks_decode_into_boxes_with_their_rival_score() -> None:
    heat = np.full((3, 8, 8), 0.01, np.float32)
    sides = np.zeros((4, 8, 8), np.float32)
    heat[1, 2, 3], heat[2, 2, 3] = 0.7, 0.2
    sides[:, 2, 3] = 0.5  # 8 px each way from the cell's centre (14, 10)
    (score, cls, box, rival), *_ = decode(heat, sides, [1])
    assert (round(score, 3), cls, [round(v, 1) for v in box], round(rival, 3)) == (0.7, 1, [6.0, 2.0, 22.0, 18.0], 0.2)


def test_the_gate_is_a_logistic_of_standardised_features_and_fits_two_kinds_apart() -> None:
    rng = np.random.default_rng(0)
    photos, renders = rng.normal(0, 1, (200, 4)), rng.normal(0, 1, (200, 4)) + [3, 0, 0, 0]
    mean, scale, w, b = fit(photos, renders)
    gate = Gate(mean.tolist(), scale.tolist(), w.tolist(), b, 0.5, {})
    assert (gate.probability(renders) >= 0.5).mean() > 0.9 and (gate.probability(photos) < 0.5).mean() > 0.9
    z = ((renders[0] - mean) / scale) @ w + b
    assert gate.probability(renders[:1])[0] == pytest.approx(1 / (1 + np.exp(-z)))


def test_the_threshold_is_the_lowest_with_few_wrong_answers_among_those_found() -> None:
    # Best candidates by score alone: 0.9 right, 0.8 right, 0.7 wrong, 0.6 right, 0.5 wrong.
    queries = [[Candidate({"score": s}, r)] for s, r in [(0.9, True), (0.8, True), (0.7, False), (0.6, True), (0.5, False)]]
    conf = lambda s: float(1 / (1 + np.exp(-10 * s)))  # noqa: E731
    # At most 25 % wrong: down to 0.6 (1 wrong of 4); at 0.5, 2 of 5.
    assert threshold(queries, {"score": 10.0}, 0.0, 0.25) == pytest.approx(conf(0.6), abs=1e-4)
    assert threshold(queries, {"score": 10.0}, 0.0, 0.0) == pytest.approx(conf(0.8), abs=1e-4)


def test_a_fine_tuned_bundle_keeps_the_composed_route_and_what_the_captures_taught(tmp_path) -> None:
    tuned = tmp_path / "tuned"
    tuned.mkdir()
    (tuned / "manifest.json").write_text(json.dumps({"name": "x-ft"}))
    captures = tmp_path / "captures"
    captures.mkdir()
    bank = json.loads((BUNDLE / COMPOSED["bank"]).read_text())
    taught = dict(bank, examples=[{"noun": "flag", "source": "cap-000001", "patches": [[0.0] * bank["dim"]]}])
    (captures / "bank.json").write_text(json.dumps(taught))
    carry_composed(BUNDLE, tuned, captures)
    assert json.loads((tuned / "manifest.json").read_text())["composed"] == COMPOSED
    for key in ("detector", "lexicon", "gate"):
        assert (tuned / COMPOSED[key]).read_bytes() == (BUNDLE / COMPOSED[key]).read_bytes()
    for part in ("trunk", "classifier"):
        assert (tuned / COMPOSED[part]["file"]).read_bytes() == (BUNDLE / COMPOSED[part]["file"]).read_bytes(), part
    carried = json.loads((tuned / COMPOSED["bank"]).read_text())
    assert carried["mean_token"] == bank["mean_token"]
    assert [e["source"] for e in carried["examples"]] == [e["source"] for e in bank["examples"]] + ["cap-000001"]
    assert carried["background"] == bank["background"], "what untaught things look like is carried too"


def test_the_trunk_is_rebuilt_to_the_manifests_digest_and_the_bank_is_its_mean_token_on_the_validation_half(tmp_path) -> None:
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    import make_trunk
    from zsg_train.bank import Trunk, mean_token
    from zsg_train.dinov2 import graph_path
    from zsg_train.gate import images_in

    spec = COMPOSED["trunk"]
    assert make_trunk.build(graph_path(), tmp_path / "trunk.onnx") == spec["sha256"]
    trunk = Trunk(tmp_path / "trunk.onnx", spec["size"])
    mean = mean_token(trunk, images_in(ROOT / "tests" / "data" / "real_photos" / "val" / "rgb"))
    bank = json.loads((BUNDLE / COMPOSED["bank"]).read_text())
    assert (bank["format"], bank["format_version"], bank["dim"]) == ("zsg-bank", 1, mean.shape[0])
    # The int8 trunk's tokens differ with the CPU's int8 kernels (AVX2 or VNNI: the model README),
    # by less than leaving one of the photographs out would move the mean.
    assert np.abs(np.array(bank["mean_token"]) - mean).max() < 1.5e-3
    # Tokens of a photograph differ from the mean: what is left after it is taken away names things.
    tokens = trunk(np.zeros((224, 224, 3), np.uint8) + 128)
    assert tokens.shape == ((spec["size"] // 14) ** 2, bank["dim"])
    assert np.allclose(np.linalg.norm(tokens, axis=1), 1.0, atol=1e-5)


def test_the_banks_background_is_what_the_trunk_makes_of_the_wallpapers_and_cut_outs() -> None:
    from zsg_train.bank import Trunk, wallpaper_examples
    from zsg_train.gate import images_in

    bank = json.loads((BUNDLE / COMPOSED["bank"]).read_text())
    background = bank["background"]
    walls = [e for e in background if e["source"].startswith("wallpaper:")]
    cutouts = [e for e in background if e["source"].startswith("tuxpaint-stamps-default:")]
    assert len(walls) + len(cutouts) == len(background) and len(cutouts) >= 300
    assert all(len(e["patches"]) == 1 and abs(np.linalg.norm(e["patches"][0]) - 1.0) < 1e-3 for e in background)
    assert all(e["noun"] for e in cutouts) and not any(e["noun"] for e in walls)
    # The first wallpapers' boxes, made again (each wallpaper draws from one seeded generator in turn).
    spec = COMPOSED["trunk"]
    trunk = Trunk(BUNDLE / spec["file"], spec["size"])
    paths = images_in(Path.home() / ".cache" / "zsg-serve" / "wallpapers")
    again = wallpaper_examples(trunk, np.array(bank["mean_token"], np.float32), paths[:3])
    assert [e.source for e in again] == [e["source"] for e in walls[:3]]
    for new, old in zip(again, walls):
        # The int8 trunk's tokens differ a little between CPUs' int8 kernels (the model README).
        assert float(np.dot(new.patches[0], old["patches"][0])) > 0.99


def test_teaching_two_nouns_does_not_make_either_appear_on_photographs_that_show_neither() -> None:
    """Measured (tools/teach_leak.py, validation half): with two nouns taught, 0 of 36 such
    queries found, against 15 when a taught noun's only rival was the other taught noun."""
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    import teach_leak

    answers = teach_leak.measure(str(ZSG), ROOT / "tests" / "data" / "real_photos" / "val", 2)
    leaks = [r for r in answers if r["id"].startswith("leak-")]
    assert len(leaks) >= 30 and all(r["route"] == "prototype" for r in leaks)
    assert sum(r["found"] for r in leaks) <= 0.05 * len(leaks), [r["query"] + " on " + r["id"] for r in leaks if r["found"]]


def test_the_default_bundle_finds_real_photos_at_its_floor(tmp_path) -> None:
    """The served route on the real validation half: measured 17 right and found of 59, 3 wrong of
    20 found, 20 of 21 absent "not found" (2026-12-22); the floors catch a broken route."""
    rows_file = tmp_path / "val.jsonl"
    subprocess.run([str(ZSG), "eval", "--data", str(ROOT / "tests" / "data" / "real_photos" / "val"), "--out", str(rows_file)], check=True, capture_output=True)
    rows = [json.loads(line) for line in rows_file.read_text().splitlines()]
    present = [r for r in rows if not r["absent"]]
    absent = [r for r in rows if r["absent"]]
    found = [r for r in rows if r["found"]]
    assert sum(r["right"] for r in present) >= 15
    assert sum(not r["found"] for r in absent) >= 18
    assert sum(not r["right"] for r in found) <= 0.25 * len(found)
    assert {"detector_class", "imagenet_class", "nearest_noun", "unknown_noun"} <= {r["route"] for r in rows}


def test_photographs_of_held_out_cut_outs_on_plain_and_dark_tables_go_to_the_photograph_route() -> None:
    """The gate is fitted without a fifth of the cut-outs; on plain and dark surfaces those go to
    the composed route (measured 100 of 100 each when the gate was fitted)."""
    import random

    from zsg_train.gate import Pooler, held_out, plain_table
    from zsg_train.stamps import catalogue

    paths = [c.path for c in catalogue()]
    assert 0.1 < sum(map(held_out, paths)) / len(paths) < 0.3
    g = json.loads((BUNDLE / COMPOSED["gate"]).read_text())
    gate = Gate(g["mean"], g["scale"], g["weights"], g["bias"], g["min_render"], g["provenance"])
    pool = Pooler(BUNDLE / COMPOSED["detector"], COMPOSED["detector_size"])
    rng = random.Random(7)
    for dark in (False, True):
        p = gate.probability(np.array([pool(im) for im in plain_table(30, dark, rng)]))
        assert (p < gate.min_render).mean() >= 0.95, (dark, np.sort(p)[-5:])


def test_no_photograph_of_the_real_photo_test_half_is_among_the_gates_examples() -> None:
    """The gate was fitted on the wallpaper packages (every file, with crops, and cut-outs pasted
    onto them) and the real-photo validation half: none of the test half's photographs."""
    from zsg_train.gate import images_in

    gate = json.loads((BUNDLE / COMPOSED["gate"]).read_text())
    sources = json.loads((ROOT / "tests" / "data" / "real_photos" / "sources.json").read_text())
    photos = gate["provenance"]["photographs"]
    assert "real_photos/val" in photos and "real_photos/test" not in photos, photos
    makefile = (ROOT / "Makefile").read_text()
    wallpaper_debs = {d.split("=")[0] for d in makefile.split("WALLPAPER_DEBS := ", 1)[1].split("\n$(CACHE)", 1)[0].replace("\\", " ").split()}
    assert wallpaper_debs and not wallpaper_debs & {im["package"] for im in sources["images"]}
    test_files = {p.name.lower() for p in images_in(ROOT / "tests" / "data" / "real_photos" / "test" / "rgb")}
    walls = images_in(Path.home() / ".cache" / "zsg-serve" / "wallpapers")
    assert walls, "the wallpapers are unpacked by `make venv-train` (make cutouts)"
    assert not {p.name.lower() for p in walls} & test_files


def test_the_imagenet_route_is_fitted_alone_and_its_best_answers_are_right_as_often_as_they_say() -> None:
    rng = np.random.default_rng(1)
    fixed = {"score": 20.0, "colour": 2.0, "": -3.0}
    # Each query: one candidate on the object (the classifier names it, p near 0.8) or none
    # (an absent object), beside three others it does not name.
    queries = []
    for k in range(60):
        present = k % 3 != 0
        q = [Candidate({"imagenet": 1.0, "imagenet_prob": float(rng.uniform(0, 0.2)), "colour": float(rng.uniform())}, False) for _ in range(3)]
        if present:
            q.append(Candidate({"imagenet": 1.0, "imagenet_prob": float(rng.uniform(0.6, 1.0)), "colour": float(rng.uniform())}, True))
        queries.append(q)
    names = ("imagenet", "imagenet_prob")
    weights, bias = fit_confidence(queries, names=names, fixed=fixed)
    assert bias == -3.0 and set(weights) == set(names) and weights["imagenet_prob"] > 0
    full = {**fixed, **weights}
    full.pop("")
    scaled = {**full, **rescale(queries, full, bias, names)}
    best = [max(q, key=lambda c: confidence(scaled, bias, c.features)) for q in queries]
    said = np.mean([confidence(scaled, bias, c.features) for c in best])
    assert abs(said - np.mean([c.right for c in best])) < 0.05, said
    assert scaled["score"] == fixed["score"] and scaled["colour"] == fixed["colour"]
