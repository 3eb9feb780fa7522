"""The composed route's confidence, fitted on the rows `zsg eval --out` writes for a validation set:
a logistic regression of "the best candidate is the object" on the candidate's features, and
the threshold that keeps the share of wrong answers among those found within a bound. The result
goes into the bundle's manifest (`composed.confidence`); the server computes the same sum.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The features fitted (the server knows more; those left out weigh 0). Few, for a few dozen rows.
FITTED = ("score", "margin", "kind_sibling", "kind_group", "kind_nearest", "similarity", "colour", "colour_asked", "relation", "relation_asked")
COMPOSED_ROUTES = ("detector_class", "nearest_noun")


@dataclass
class Candidate:
    """One candidate of a validation query: its features, and whether it is the object."""

    features: dict[str, float]
    right: bool


def read_queries(paths: list[Path]) -> list[list[Candidate]]:
    """Each composed-route query of `zsg eval --out` files as its candidates (other routes are not
    this calibration's); a candidate is the object when it overlaps the target at IoU >= 0.5."""
    out = []
    for p in paths:
        for line in p.read_text().splitlines():
            r = json.loads(line)
            if r["route"] in COMPOSED_ROUTES and r["candidates"]:
                out.append([Candidate(c["features"], not r["absent"] and c["iou"] >= 0.5) for c in r["candidates"]])
    return out


def fit(queries: list[list[Candidate]], l2: float = 1e-3, steps: int = 20000, lr: float = 1.0) -> tuple[dict[str, float], float]:
    """Weights per feature name and the bias, by L2-penalised logistic regression over every
    candidate, each query weighing as much as any other (plain features: the server applies the
    weights to the features as they are)."""
    x = np.array([[c.features.get(f, 0.0) for f in FITTED] for q in queries for c in q], np.float64)
    y = np.array([c.right for q in queries for c in q], np.float64)
    sw = np.array([1.0 / len(q) for q in queries for _ in q]) * len(queries)
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        g = (1.0 / (1.0 + np.exp(-(x @ w + b))) - y) * sw
        w -= lr * (x.T @ g / sw.sum() + l2 * w)
        b -= lr * g.sum() / sw.sum()
    return {f: round(float(v), 4) for f, v in zip(FITTED, w)}, round(float(b), 4)


def confidence(weights: dict[str, float], bias: float, features: dict[str, float]) -> float:
    z = bias + sum(weights.get(k, 0.0) * v for k, v in features.items())
    return float(1.0 / (1.0 + np.exp(-z)))


def threshold(queries: list[list[Candidate]], weights: dict[str, float], bias: float, max_wrong: float) -> float:
    """The lowest threshold at which at most `max_wrong` of the found answers (each query's most
    confident candidate) are wrong (above the highest confidence seen when no threshold is)."""
    best = [max(((confidence(weights, bias, c.features), c.right) for c in q), key=lambda t: t[0]) for q in queries]
    best.sort(reverse=True)
    t = best[0][0] + 1e-3 if best else 0.5
    wrong = 0
    for k, (c, right) in enumerate(best, 1):
        wrong += not right
        if wrong / k <= max_wrong:
            t = c
    return round(t, 4)


def update_manifest(bundle: Path, rows_from: list[Path], max_wrong: float) -> dict:
    """Fits on the rows and writes the rule into the bundle's manifest; returns the rule."""
    queries = read_queries(rows_from)
    if len(queries) < 10:
        raise ValueError(f"{len(queries)} composed-route queries in {', '.join(map(str, rows_from))}: too few to fit on")
    weights, bias = fit(queries)
    t = threshold(queries, weights, bias, max_wrong)
    path = bundle / "manifest.json"
    m = json.loads(path.read_text())
    c = m["composed"]["confidence"]
    c.update(weights=weights, bias=bias, min_confidence=t)
    m.setdefault("provenance", {})["composed_confidence_chosen_on"] = f"{len(queries)} composed-route queries of {', '.join(map(str, rows_from))}; threshold: at most {max_wrong:.0%} wrong among found"
    path.write_text(json.dumps(m, indent=2) + "\n")
    return c
