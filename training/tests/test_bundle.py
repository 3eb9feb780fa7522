"""The committed default bundle: loads, matches its manifest, and keeps an accuracy floor on a
fixed small held-out split (seed 555, never used in training)."""

from __future__ import annotations

import json
import subprocess

from conftest import ROOT, ZSG
from zsg_train import checkpoint
from zsg_train.data import GroundingData, Preprocess
from zsg_train.evaluate import evaluate
from zsg_train.model import ModelConfig
from zsg_train.words import WordVectors

BUNDLE = ROOT / "models" / "zsg-lite-synth"
# Measured 92.5% (111/120) on 2026-12-15 for the stage-3 and the stage-4 bundle (earlier: 75.8%,
# 85.0%); the floor catches a broken, swapped or stale bundle, not small drifts.
FLOOR_OVERALL = 0.85


def test_default_bundle_accuracy_floor(tmp_path) -> None:
    m = json.loads((BUNDLE / "manifest.json").read_text())
    model, _ = checkpoint.load_model(BUNDLE / "weights.pt")
    # (Keys newer than a bundle take their defaults, as when its weights load.)
    assert ModelConfig(**m["network"]) == model.cfg
    words = WordVectors.load(BUNDLE, m["words"]["dim"])
    assert len(words.words) == m["words"]["count"]
    data = tmp_path / "split"
    subprocess.run([str(ZSG), "synth", "--out", str(data), "--scenes", "40", "--seed", "555", "--styles", "desk,kitchen,meeting-room,small-table", "--split", "test"], check=True, capture_output=True)
    report = evaluate(model, GroundingData(data, Preprocess(), words, workers=1))
    print(json.dumps(report, indent=1))
    assert report["overall"]["n"] == 120
    assert report["overall"]["accuracy"] >= FLOOR_OVERALL, report["overall"]
