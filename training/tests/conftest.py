"""Fixtures for the training tests: a tiny generated dataset and word vectors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))
ZSG = ROOT / "target" / "release" / "zsg"

torch.set_num_threads(2)


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    if not ZSG.exists():
        pytest.fail(f"{ZSG} is missing: run `make test` (it builds the binary first)")
    out = tmp_path_factory.mktemp("tiny")
    subprocess.run([str(ZSG), "synth", "--out", str(out), "--scenes", "12", "--seed", "77", "--size", "320x240", "--disambiguation", "0.5"], check=True, capture_output=True)
    return out


@pytest.fixture(scope="session")
def words():
    from zsg_train.words import glove_subset

    vocab = subprocess.run([str(ZSG), "synth", "--print-vocab"], check=True, capture_output=True, text=True).stdout.split()
    return glove_subset(1000, vocab)
