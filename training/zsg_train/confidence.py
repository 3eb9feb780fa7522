"""A score that means something: the answer's logit calibrated (Platt scaling) into the
probability that the answer is right, and a threshold below which the server answers "not
found". Fitted on validation queries, absent-object queries among them (never right)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


def _sigmoid(z: float) -> float:
    """1 / (1 + e^-z) without overflow for large |z|."""
    return 1 / (1 + math.exp(-z)) if z >= 0 else math.exp(z) / (1 + math.exp(z))


@dataclass(frozen=True)
class Confidence:
    """confidence = sigmoid(a * logit + b); an answer passes at confidence >= min_confidence.
    The manifest's `boxes.confidence`."""

    a: float = 1.0
    b: float = 0.0
    min_confidence: float = 0.0

    def of(self, logit: float) -> float:
        return _sigmoid(self.a * logit + self.b)

    def passes(self, logit: float) -> bool:
        return self.of(logit) >= self.min_confidence

    def to_manifest(self) -> dict:
        return {k: round(v, 6) for k, v in asdict(self).items()}


def fit_platt(logits: list[float], right: list[bool], iterations: int = 100) -> tuple[float, float]:
    """Logistic regression of `right` on the logit (Newton's method, Platt's smoothed targets so
    that a perfectly separable set still gives finite a, b)."""
    n_pos = sum(right)
    n_neg = len(right) - n_pos
    if n_pos == 0 or n_neg == 0:
        raise ValueError("calibration needs both right and wrong (or absent) answers")
    hi, lo = (n_pos + 1) / (n_pos + 2), 1 / (n_neg + 2)
    t = [hi if r else lo for r in right]
    a, b = 1.0, 0.0
    for _ in range(iterations):
        ga = gb = haa = hab = hbb = 0.0
        for x, y in zip(logits, t):
            p = _sigmoid(a * x + b)
            w = max(p * (1 - p), 1e-12)
            ga += (p - y) * x
            gb += p - y
            haa += w * x * x
            hab += w * x
            hbb += w
        det = haa * hbb - hab * hab
        if det <= 0:
            break
        da, db = (hbb * ga - hab * gb) / det, (haa * gb - hab * ga) / det
        a, b = a - da, b - db
        if abs(da) < 1e-9 and abs(db) < 1e-9:
            break
    return a, b


def choose_threshold(confidences_of_right: list[float], keep: float) -> float:
    """The highest threshold that still lets at least `keep` of the right answers pass."""
    c = sorted(confidences_of_right)
    if not c:
        raise ValueError("no right answers to keep")
    drop = math.floor((1 - keep) * len(c))
    return c[min(drop, len(c) - 1)]


def calibrate(scored: list[tuple[bool, float, bool]], keep: float = 0.97) -> Confidence:
    """From validation answers (hit, logit, absent): Platt's a, b and the threshold keeping
    `keep` of the right answers."""
    logits = [z for _, z, _ in scored]
    right = [h and not absent for h, _, absent in scored]
    a, b = fit_platt(logits, right)
    c = Confidence(a, b)
    return Confidence(a, b, choose_threshold([c.of(z) for z, r in zip(logits, right) if r], keep))


def precision_recall(scored: list[tuple[bool, float, bool]], confidence: Confidence, thresholds: list[float]) -> list[dict]:
    """For each threshold: the share of passing answers that are right (precision), of right
    answers that pass (recall), and of absent-object queries answered "not found"."""
    rows = []
    for t in thresholds:
        passing = [(h and not ab) for h, z, ab in scored if confidence.of(z) >= t]
        right = [confidence.of(z) >= t for h, z, ab in scored if h and not ab]
        absent = [confidence.of(z) < t for h, z, ab in scored if ab]
        rows.append(
            {
                "threshold": t,
                "precision": sum(passing) / len(passing) if passing else 1.0,
                "recall": sum(right) / len(right) if right else 0.0,
                "absent_not_found": sum(absent) / len(absent) if absent else None,
            }
        )
    return rows
