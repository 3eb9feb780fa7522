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


def test_on_a_cpu_with_other_int8_kernels_only_the_networks_figures_are_compared_loosely(committed, tmp_path) -> None:
    other = "vnni" if committed["int8_kernels"] == "avx2" else "avx2"
    fresh = copy.deepcopy(committed)
    fresh["int8_kernels"] = other
    # As measured on an AVX-512 VNNI machine against the AVX2 figures.
    fresh["real_test_network_alone"]["found"] += 2
    fresh["example"]["the apples"]["best"]["x1"] -= 160
    fresh["example"]["the red mug"]["best"]["confidence"] += 0.12
    assert figures.agree(committed, fresh) == []
    assert figures.agree(committed, dict(fresh, int8_kernels=committed["int8_kernels"])) != []
    # The composed route's figures and a larger change of the network's are still caught.
    fresh["real_test"]["right_found"] += 2
    fresh["real_test_network_alone"]["found"] += 2
    assert [b.split(":")[0] for b in figures.agree(committed, fresh)] == ["real_test.right_found", "real_test_network_alone.found"]
    info = tmp_path / "cpuinfo"
    info.write_text("processor : 0\nflags : fpu sse2 avx2 fma avx512f avx512bw\n")
    assert figures.int8_kernels(info) == "avx2"
    info.write_text("processor : 0\nflags : fpu sse2 avx2 fma avx512f avx512bw avx512_vnni\n")
    assert figures.int8_kernels(info) == "vnni"
