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
# The ImageNet route's own features, fitted on its queries alone with every other weight kept
# (`--route imagenet_class`): its candidates are named by the classifier, not the detector.
IMAGENET_FITTED = ("imagenet", "imagenet_prob", "imagenet_margin", "imagenet_objectness", "imagenet_level")
IMAGENET_ROUTE = "imagenet_class"


@dataclass
class Candidate:
    """One candidate of a validation query: its features, and whether it is the object."""

    features: dict[str, float]
    right: bool


def read_queries(paths: list[Path], routes: tuple[str, ...] = COMPOSED_ROUTES) -> list[list[Candidate]]:
    """Each query of `routes` in `zsg eval --out` files as its candidates (other routes are not
    this calibration's; for the ImageNet route, every query a candidate of which the classifier
    named); a candidate is the object when it overlaps the target at IoU >= 0.5."""
    out = []
    for p in paths:
        for line in p.read_text().splitlines():
            r = json.loads(line)
            ours = r["route"] in routes or (IMAGENET_ROUTE in routes and any(c["features"].get("imagenet", 0.0) for c in r["candidates"]))
            if ours and r["candidates"]:
                out.append([Candidate(c["features"], not r["absent"] and c["iou"] >= 0.5) for c in r["candidates"]])
    return out


def fit(
    queries: list[list[Candidate]], l2: float = 1e-3, steps: int = 20000, lr: float = 1.0, names: tuple[str, ...] = FITTED, fixed: dict[str, float] | None = None
) -> tuple[dict[str, float], float]:
    """Weights per feature of `names` and the bias, by L2-penalised logistic regression over every
    candidate, each query weighing as much as any other (plain features: the server applies the
    weights to the features as they are). With `fixed` (weights, the bias under ""), those stay
    as they are and add to every logit; the returned bias is then the fixed one."""
    x = np.array([[c.features.get(f, 0.0) for f in names] for q in queries for c in q], np.float64)
    offset = np.array([fixed.get("", 0.0) + sum(w * c.features.get(f, 0.0) for f, w in fixed.items() if f and f not in names) for q in queries for c in q]) if fixed else 0.0
    y = np.array([c.right for q in queries for c in q], np.float64)
    sw = np.array([1.0 / len(q) for q in queries for _ in q]) * len(queries)
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        g = (1.0 / (1.0 + np.exp(-(x @ w + b + offset))) - y) * sw
        w -= lr * (x.T @ g / sw.sum() + l2 * w)
        if fixed is None:
            b -= lr * g.sum() / sw.sum()
    return {f: round(float(v), 4) for f, v in zip(names, w)}, round(float(b if fixed is None else fixed.get("", 0.0)), 4)


def rescale(queries: list[list[Candidate]], weights: dict[str, float], bias: float, names: tuple[str, ...], l2: float = 1e-2, steps: int = 20000, lr: float = 0.5) -> dict[str, float]:
    """`names`' weights scaled by a and the first name's (an indicator of the route) shifted by
    b, fitted so that each query's most confident candidate is right as often as its confidence
    says: the per-candidate fit ranks candidates, but a query's best is what a robot acts on."""
    best = [max(q, key=lambda c: confidence(weights, bias, c.features)) for q in queries]
    own = np.array([sum(weights.get(f, 0.0) * c.features.get(f, 0.0) for f in names) for c in best])
    rest = np.array([bias + sum(w * c.features.get(f, 0.0) for f, w in weights.items() if f not in names) for c in best])
    y = np.array([c.right for c in best], np.float64)
    a, b = 1.0, 0.0
    for _ in range(steps):
        g = 1.0 / (1.0 + np.exp(-(rest + a * own + b))) - y
        a -= lr * (float(g @ own) / len(y) + l2 * (a - 1.0))
        b -= lr * float(g.sum()) / len(y)
    out = {f: round(float(a * weights.get(f, 0.0)), 4) for f in names}
    out[names[0]] = round(out[names[0]] + b, 4)
    return out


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


def update_manifest(bundle: Path, rows_from: list[Path], max_wrong: float, route: str | None = None) -> dict:
    """Fits on the rows and writes the rule into the bundle's manifest; returns the rule. With
    `route` (the ImageNet route's name), only that route's own weights are fitted, on its queries,
    the rest of the rule and the threshold kept."""
    path = bundle / "manifest.json"
    m = json.loads(path.read_text())
    c = m["composed"]["confidence"]
    sources = ", ".join(map(str, rows_from))
    if route == IMAGENET_ROUTE:
        queries = read_queries(rows_from, (IMAGENET_ROUTE,))
        if len(queries) < 10:
            raise ValueError(f"{len(queries)} {route} queries in {sources}: too few to fit on")
        weights, _ = fit(queries, names=IMAGENET_FITTED, fixed={**c["weights"], "": c["bias"]})
        c["weights"].update(weights)
        c["weights"].update(rescale(queries, c["weights"], c["bias"], IMAGENET_FITTED))
        m.setdefault("provenance", {})["imagenet_confidence_chosen_on"] = (
            f"{len(queries)} {route} queries of {sources}: its own features' weights (ranking every candidate, then scaled so that each query's best is right as often as its confidence says), the rest of the rule and its threshold as they were"
        )
    elif route is None:
        queries = read_queries(rows_from)
        if len(queries) < 10:
            raise ValueError(f"{len(queries)} composed-route queries in {sources}: too few to fit on")
        weights, bias = fit(queries)
        t = threshold(queries, weights, bias, max_wrong)
        c.update(weights=weights, bias=bias, min_confidence=t)
        m.setdefault("provenance", {})["composed_confidence_chosen_on"] = f"{len(queries)} composed-route queries of {sources}; threshold: at most {max_wrong:.0%} wrong among found"
    else:
        raise ValueError(f"no calibration of route {route!r}: fit the composed routes together, or {IMAGENET_ROUTE} alone")
    path.write_text(json.dumps(m, indent=2) + "\n")
    return c
