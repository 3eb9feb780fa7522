"""Every figure the READMEs give about the default bundle is what a run of that bundle says:
the marked blocks are what tools/figures.py writes from the committed measurements, and a fresh
run (the real-photo halves and the worked example whole, the synthetic sets on their first
scenes) agrees with those measurements within noise."""

from __future__ import annotations

import copy
import json
import sys

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import figures  # noqa: E402


@pytest.fixture(scope="module")
def committed() -> dict:
    return json.loads(figures.FIGURES.read_text())


def test_the_committed_text_the_measurements_and_a_fresh_run_agree(zsg) -> None:
    bad = figures.check()
    assert not bad, "\n".join(bad)


def test_a_block_edited_by_hand_is_caught(committed, tmp_path, monkeypatch) -> None:
    readme = tmp_path / "README.md"
    text = (ROOT / "README.md").read_text()
    want = figures.blocks(committed)["real-photos"]
    assert want in text
    readme.write_text(text.replace(want, want.replace("| test half (", "| test half, by hand (", 1)))
    monkeypatch.setattr(figures, "DOCS", [readme])
    monkeypatch.setattr(figures, "measure", lambda whole: committed)
    assert any("not what" in b for b in figures.check())


def test_a_fresh_run_off_by_more_than_noise_is_caught(committed) -> None:
    fresh = copy.deepcopy(committed)
    assert figures.agree(committed, fresh) == []
    fresh["real_test"]["right_found"] += 1
    assert figures.agree(committed, fresh) == [], "one query may cross a threshold on another CPU"
    fresh["real_test"]["right_found"] += 1
    fresh["example"]["the red mug"]["best"]["confidence"] += 0.05
    fresh["natural"] = dict(committed["natural"], right_found=committed["natural"]["right_found"] // 2)
    bad = figures.agree(committed, fresh)
    assert [b.split(":")[0] for b in bad] == ["real_test.right_found", "example 'the red mug'", "natural.right_found"], bad
