"""The committed default bundle: loads, matches its manifest, and keeps an accuracy floor on a
fixed small held-out split (seed 555, never used in training)."""

from __future__ import annotations

import json
import subprocess

import pytest
import torch
from conftest import ROOT, ZSG
from zsg_train import checkpoint
from zsg_train.anchors import iou as box_iou
from zsg_train.data import GroundingData, Preprocess, is_plural, union
from zsg_train.evaluate import evaluate, predict
from zsg_train.export import confidence_rule, decoding
from zsg_train.model import ModelConfig
from zsg_train.onnx_model import OnnxModel
from zsg_train.words import WordVectors

BUNDLE = ROOT / "models" / "zsg-lite-synth"
# Measured 96.7% (116/120) on 2026-12-15 for the stage-5 bundle (stages 3 and 4: 92.5%; earlier
# 75.8%, 85.0%); the floor catches a broken, swapped or stale bundle, not small drifts.
FLOOR_OVERALL = 0.85
# Real photographs (tests/data/real_photos/val, grown for issue 31 to 59 present-object queries
# and 21 absent-object ones): the committed stage-6 bundle measured 9 right and 11 "not found"
# on 2026-12-20 (on the 24 + 13 queries before: 4 and 7); the floors sit a little under, so that
# a bundle that stopped seeing real photos, or lost its calibration, fails.
REAL_VAL_PRESENT, REAL_VAL_ABSENT = 59, 21
REAL_VAL_HITS = 9
REAL_VAL_NOT_FOUND = 11


def test_default_bundle_accuracy_floor(tmp_path) -> None:
    m = json.loads((BUNDLE / "manifest.json").read_text())
    model, _ = checkpoint.load_model(BUNDLE / "weights.pt")
    # (Keys newer than a bundle take their defaults, as when its weights load.)
    assert ModelConfig(**m["network"]) == model.cfg
    words = WordVectors.load(BUNDLE, m["words"]["dim"])
    assert len(words.words) == m["words"]["count"]
    data = tmp_path / "split"
    subprocess.run([str(ZSG), "synth", "--out", str(data), "--scenes", "40", "--seed", "555", "--styles", "desk,kitchen,meeting-room,small-table", "--split", "test"], check=True, capture_output=True)
    split = GroundingData(data, Preprocess.from_manifest(m), words, workers=1)
    # The graph the server runs (int8) is scored; it must answer as the weights it was made from.
    served = OnnxModel(BUNDLE)
    report = evaluate(served, split)
    print(json.dumps(report, indent=1))
    assert report["overall"]["n"] == 120
    assert report["overall"]["accuracy"] >= FLOOR_OVERALL, report["overall"]
    graph, weights = predict(served, split), predict(model, split)
    agree = sum(graph[i] == weights[i] for i in graph) / len(graph)
    assert agree >= 0.95, f"the {m['graph']['precision']} graph and the weights agree on {agree:.1%} of the queries"


def test_default_bundle_real_photo_floor_and_its_not_found_threshold() -> None:
    m = json.loads((BUNDLE / "manifest.json").read_text())
    words = WordVectors.load(BUNDLE, m["words"]["dim"])
    voting, plural = decoding(m)
    real = GroundingData(ROOT / "tests" / "data" / "real_photos" / "val", Preprocess.from_manifest(m), words, workers=1)
    report = evaluate(OnnxModel(BUNDLE), real, None, voting, plural, confidence_rule(m))
    print(json.dumps(report, indent=1))
    assert report["overall"]["n"] == REAL_VAL_PRESENT
    assert round(report["overall"]["accuracy"] * REAL_VAL_PRESENT) >= REAL_VAL_HITS - 1, report["overall"]
    assert confidence_rule(m) is not None, "the default bundle is calibrated (boxes.confidence)"
    absent = report["confidence/absent_not_found"]
    assert absent["n"] == REAL_VAL_ABSENT and round(absent["accuracy"] * REAL_VAL_ABSENT) >= REAL_VAL_NOT_FOUND - 2, absent


def test_the_server_answers_plural_queries_as_the_evaluation_does(tmp_path) -> None:
    """The committed bundle through `zsg ground` (the server's preprocessing and decoder): plural
    phrases are read as plural and answered with the union of their objects (listed with it), and
    each answer hits or misses the box around all the phrase's objects as Python's evaluation of
    the same query says (the accuracy a bundle's README reports is the server's)."""
    import os

    if not os.environ.get("ZSG_ORT_LIB"):
        pytest.skip("needs ONNX Runtime for the server (`make test` sets ZSG_ORT_LIB)")
    data = tmp_path / "split"
    subprocess.run([str(ZSG), "synth", "--out", str(data), "--scenes", "40", "--seed", "556", "--styles", "desk,kitchen,meeting-room,small-table", "--split", "test"], check=True, capture_output=True)
    m = json.loads((BUNDLE / "manifest.json").read_text())
    dataset = GroundingData(data, Preprocess.from_manifest(m), WordVectors.load(BUNDLE, m["words"]["dim"]), workers=1)
    python_hits = predict(OnnxModel(BUNDLE), dataset)
    plural = [i for i, s in enumerate(dataset.samples) if is_plural(s)][:12]
    assert len(plural) >= 8
    agree = hits = 0
    for i in plural:
        s = dataset.samples[i]
        # Every answer, whatever its confidence: this compares decoding, not the threshold.
        out = subprocess.run(
            [str(ZSG), "ground", "--model", str(BUNDLE), "--min-confidence", "0", "--image", str(data / s["image"]), "--query", s["query"]], check=True, capture_output=True, text=True
        ).stdout
        answer = json.loads(out)["boxes"][0]
        assert len(answer["objects"]) >= 1, f"{s['query']!r} not read as plural"
        for edge, pick in (("x1", min), ("y1", min), ("x2", max), ("y2", max)):
            assert abs(answer[edge] - pick(o[edge] for o in answer["objects"])) < 1e-3
        got = torch.tensor([[answer["x1"], answer["y1"], answer["x2"], answer["y2"]]])
        hit = float(box_iou(got, torch.tensor([union(s["boxes"])]))[0, 0]) >= 0.5
        hits += hit
        agree += hit == python_hits[i]
    print(f"{hits} of {len(plural)} plural answers hit; the server and the evaluation agree on {agree}")
    # (Measured: 9 of 12 hit, all 12 agree; OpenCV's and the server's CLAHE and resize may differ
    # by a grey level, which could move one borderline box.)
    assert agree >= len(plural) - 1 and hits >= len(plural) // 2
