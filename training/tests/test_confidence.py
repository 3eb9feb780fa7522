"""Calibrating the answer's logit into a confidence, and the "not found" threshold."""

from __future__ import annotations

import math
import random

import pytest
from zsg_train.confidence import Confidence, calibrate, choose_threshold, fit_platt, precision_recall


def test_platt_scaling_recovers_the_slope_and_offset_that_made_the_labels() -> None:
    rng = random.Random(0)
    logits = [rng.uniform(-6, 4) for _ in range(4000)]
    right = [rng.random() < 1 / (1 + math.exp(-(1.5 * z + 2.0))) for z in logits]
    a, b = fit_platt(logits, right)
    assert a == pytest.approx(1.5, abs=0.15) and b == pytest.approx(2.0, abs=0.2)


def test_the_threshold_keeps_the_asked_share_of_right_answers() -> None:
    conf = [i / 100 for i in range(100)]
    t = choose_threshold(conf, 0.95)
    assert sum(c >= t for c in conf) == 95
    assert choose_threshold(conf, 1.0) == 0.0


def test_calibration_separates_absent_queries_from_right_answers_when_their_logits_do() -> None:
    rng = random.Random(1)
    right = [(True, rng.gauss(1.0, 0.7), False) for _ in range(300)]
    wrong = [(False, rng.gauss(-2.0, 0.7), False) for _ in range(60)]
    absent = [(False, rng.gauss(-3.0, 0.7), True) for _ in range(200)]
    rule = calibrate(right + wrong + absent, keep=0.97)
    assert rule.a > 0
    assert sum(rule.passes(z) for _, z, _ in right) >= 0.97 * 300
    assert sum(not rule.passes(z) for _, z, _ in absent) >= 0.95 * 200
    rows = precision_recall(right + wrong + absent, rule, [rule.min_confidence, 0.999999])
    assert rows[0]["recall"] >= 0.97 and rows[0]["absent_not_found"] >= 0.95
    assert rows[1]["recall"] < 0.5


def test_calibration_refuses_a_set_with_no_wrong_answers() -> None:
    with pytest.raises(ValueError, match="both right and wrong"):
        fit_platt([0.1, 0.2], [True, True])
    assert Confidence().of(0.0) == 0.5 and Confidence(min_confidence=0.6).passes(0.0) is False
