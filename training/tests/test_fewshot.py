"""The fine-tuning job's pieces that need no model: the split of captured samples and the
progress file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from zsg_train.fewshot import Progress, carry_calibration, split, write_progress


def captures(tmp: Path, n: int) -> Path:
    d = tmp / "captures"
    (d / "rgb").mkdir(parents=True)
    lines = []
    for i in range(n):
        (d / "rgb" / f"cap-{i:06d}.png").write_bytes(bytes([i]))
        lines.append(json.dumps({"version": 1, "id": f"cap-{i:06d}", "image": f"rgb/cap-{i:06d}.png", "width": 4, "height": 4, "query": f"object {i}", "boxes": [[0, 0, 2, 2]]}))
    # Out of id order on disk: the split follows ids, not lines.
    (d / "samples.jsonl").write_text("\n".join(reversed(lines)) + "\n")
    return d


def test_every_nth_sample_is_held_out_and_both_parts_are_datasets_of_their_own(tmp_path: Path) -> None:
    parts = split(captures(tmp_path, 10), tmp_path / "job", 4)
    assert (parts.train_count, parts.holdout_count) == (8, 2)
    held = [json.loads(line)["id"] for line in (parts.holdout / "samples.jsonl").read_text().splitlines()]
    assert held == ["cap-000003", "cap-000007"]
    train = [json.loads(line) for line in (parts.train / "samples.jsonl").read_text().splitlines()]
    assert all((parts.train / s["image"]).read_bytes() == bytes([int(s["id"][4:])]) for s in train)
    assert not set(held) & {s["id"] for s in train}


def test_too_few_samples_to_hold_some_out_are_refused_with_the_count(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="3 captured samples"):
        split(captures(tmp_path, 3), tmp_path / "job", 4)


def test_with_a_named_check_set_every_sample_trains_and_the_check_is_that_set(tmp_path: Path) -> None:
    check = tmp_path / "check"
    check.mkdir()
    (check / "samples.jsonl").write_text('{"id": "a"}\n{"id": "b"}\n{"id": "c"}\n')
    parts = split(captures(tmp_path, 5), tmp_path / "job", 4, check)
    assert (parts.train_count, parts.holdout_count, parts.holdout) == (5, 3, check)
    assert len((parts.train / "samples.jsonl").read_text().splitlines()) == 5
    (check / "samples.jsonl").write_text("")
    with pytest.raises(ValueError, match="0 in the held-out set"):
        split(captures(tmp_path / "again", 5), tmp_path / "job2", 4, check)


def test_the_progress_file_is_replaced_whole(tmp_path: Path) -> None:
    f = tmp_path / "progress.json"
    write_progress(f, Progress("training", step=3, steps=10, loss=0.5))
    write_progress(f, Progress("done", step=10, steps=10, report={"better": True}))
    assert json.loads(f.read_text())["report"] == {"better": True}
    assert [p.name for p in tmp_path.iterdir()] == ["progress.json"]


def test_a_fine_tuned_bundle_carries_its_parents_calibration_and_says_so(tmp_path: Path) -> None:
    rule = {"a": 1.5, "b": -0.2, "min_confidence": 0.53}
    parent, tuned = tmp_path / "parent", tmp_path / "tuned"
    for d, m in [(parent, {"name": "zsg-lite", "boxes": {"confidence": rule}}), (tuned, {"name": "zsg-lite-ft", "boxes": {}, "provenance": {"finetune_steps": 60}})]:
        d.mkdir()
        (d / "manifest.json").write_text(json.dumps(m))
    said = carry_calibration(parent, tuned)
    t = json.loads((tuned / "manifest.json").read_text())
    assert t["boxes"]["confidence"] == rule
    assert "carried from zsg-lite" in said and "not refitted" in said and "0.53" in said, said
    assert t["provenance"] == {"finetune_steps": 60, "calibration": said}
    # A parent without calibration gives a bundle without one, and the report says that too.
    (parent / "manifest.json").write_text(json.dumps({"name": "plain", "boxes": {}}))
    said = carry_calibration(parent, tuned)
    assert said.startswith("none: plain has no calibration"), said
