"""Paired comparison of two models on the same queries, against hand-computed values."""

import pytest
from zsg_train.confidence import Confidence
from zsg_train.evaluate import absent_report, breakdown, paired_change


def test_paired_change_counts_discordant_queries_and_gives_the_exact_p_value() -> None:
    before = {"a": True, "b": False, "c": False, "d": True}
    after = {"a": True, "b": True, "c": True, "d": False, "extra": True}  # ids only in one file are ignored
    r = paired_change(before, after)
    assert (r["n"], r["gained"], r["lost"]) == (4, 2, 1)
    assert (r["before"], r["after"]) == (0.5, 0.75)
    assert r["p_value"] == 1.0  # 2 * (C(3,0) + C(3,1)) / 2^3, capped at 1
    ten_gained = paired_change({str(i): False for i in range(12)}, {str(i): i < 10 for i in range(12)})
    assert ten_gained["p_value"] == pytest.approx(2 / 1024)  # 2 * C(10,0) / 2^10


def test_paired_change_refuses_files_of_different_datasets() -> None:
    with pytest.raises(ValueError, match="same dataset"):
        paired_change({"a": True}, {"b": True})


def test_breakdown_files_a_query_with_several_boxes_under_plural() -> None:
    box = [0, 0, 10, 10]
    samples = [
        {"id": "a", "boxes": [box]},  # no target_kind: a category query
        {"id": "b", "boxes": [box, [20, 20, 30, 30]]},  # no target_kind, two boxes: plural
        {"id": "c", "boxes": [box], "target_kind": "spatial", "disambiguation": True, "needs": "position"},
    ]
    r = breakdown(samples, {0: True, 1: False, 2: True})
    assert r["kind/category"] == {"accuracy": 1.0, "n": 1}
    assert r["kind/plural"] == {"accuracy": 0.0, "n": 1}
    assert r["instances/multi"]["n"] == 2 and r["instances/single"]["n"] == 1
    assert r["disambiguation/needs_position"] == {"accuracy": 1.0, "n": 1}


def test_at_the_threshold_right_answers_count_only_when_given_and_confident_wrong_ones_are_counted() -> None:
    box = [0, 0, 10, 10]
    samples = [{"id": s, "boxes": [box]} for s in "abcd"] + [{"id": "e", "boxes": [], "absent": True}]
    # (hit, logit): right and confident, right but under the threshold, wrong and confident,
    # wrong and under it; an absent-object query answered under it.
    scored = {0: (True, 3.0), 1: (True, -3.0), 2: (False, 2.0), 3: (False, -2.0), 4: (False, -1.0)}
    r = absent_report(samples, scored, Confidence(a=1.0, b=0.0, min_confidence=0.5))
    assert r["confidence/right_and_found"] == {"accuracy": 0.25, "n": 4}
    assert r["confidence/wrong_answers_pass"] == {"accuracy": 0.5, "n": 2}
    assert r["confidence/absent_not_found"] == {"accuracy": 1.0, "n": 1}


def test_unseen_categories_are_reported_apart() -> None:
    box = [0, 0, 10, 10]
    samples = [{"id": "a", "boxes": [box], "unseen": True}, {"id": "b", "boxes": [box], "unseen": False}, {"id": "c", "boxes": [box]}]
    r = breakdown(samples, {0: True, 1: False, 2: False})
    assert r["words/unseen"] == {"accuracy": 1.0, "n": 1}
