"""Accuracy at IoU >= 0.5 (as the paper reports it), broken down by query kind, by what a query
needs (category / colour / position), single- vs multi-instance, scene style, held-out words and
(on real photos) objects of categories never trained."""

from __future__ import annotations

import json
import math
import random
from collections import defaultdict
from pathlib import Path

import torch

from .anchors import BoxVoting, PluralUnion, create_anchors, decode, iou, plural_union, vote
from .confidence import Confidence, precision_recall
from .data import Batch, GroundingData, batches, is_absent, is_plural
from .model import ZSGNet
from .onnx_model import OnnxModel


def scores(model: ZSGNet | OnnxModel, b: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(scores [Q, A, 1], regression [Q, A, 4], whether each query reads as plural [Q]) from the
    PyTorch network or a bundle's ONNX graph."""
    if isinstance(model, OnnxModel):
        return model.scores(b)
    feats = [f[b.owner] for f in model.visual(b.images, b.tokens, b.heat)]
    lang = model.sentence(b.qvec, b.qlens)
    att, reg = model.fuse_and_score(feats, lang, model.class_weights(b.qvec))
    plural = model.plural_logit(lang) >= 0 if model.plurality is not None else torch.zeros(len(b.sample_ids), dtype=torch.bool)
    return att, reg, plural


def predict(model: ZSGNet | OnnxModel, data: GroundingData, voting: BoxVoting | None = BoxVoting(), images_per_batch: int = 8, plural: PluralUnion = PluralUnion()) -> dict[int, bool]:
    """Sample index -> whether the answer box (decoded as the server decodes it: the top anchor's
    box refined by `voting`, or for a query the plurality output calls plural the `plural` union)
    hits the target (IoU >= 0.5 with the union box; never for a query naming nothing there)."""
    return {sid: hit for sid, (hit, _) in predict_scored(model, data, voting, images_per_batch, plural).items()}


@torch.no_grad()
def predict_scored(
    model: ZSGNet | OnnxModel, data: GroundingData, voting: BoxVoting | None = BoxVoting(), images_per_batch: int = 8, plural: PluralUnion = PluralUnion()
) -> dict[int, tuple[bool, float]]:
    """As `predict`, with the answer's logit (the top anchor's score before the sigmoid): what
    calibration turns into a confidence that tells a right answer from a wrong or absent one."""
    if isinstance(model, ZSGNet):
        model.eval()
    anchors = create_anchors(model.cfg.feature_sizes(), model.cfg.anchor_scale)
    # Candidates as many as the server's decoder takes: 64 for one box, 50 per box for several.
    one, several = 64, max(64, 50 * plural.max_boxes)
    hits = {}
    for b in batches(data, images_per_batch, random.Random(0), augment=False):
        att, reg, read_plural = scores(model, b)
        logits, best = att[..., 0].topk(several if read_plural.any() else one, dim=1)
        for k, sid in enumerate(b.sample_ids):
            if read_plural[k]:
                box = plural_union(decode(anchors[best[k]], reg[k, best[k]]), logits[k], plural, voting)
            else:
                n = one if voting else 1
                box = vote(decode(anchors[best[k, :n]], reg[k, best[k, :n]]), logits[k, :n], voting)
            hits[sid] = (bool(iou(box[None], b.targets[k : k + 1])[0, 0] >= 0.5), float(logits[k, 0]))
    return hits


def breakdown(samples: list[dict], hits: dict[int, bool]) -> dict:
    groups: dict[str, list[bool]] = defaultdict(list)
    for i, s in enumerate(samples):
        if i not in hits:
            continue
        h = hits[i]
        if is_absent(s):
            continue  # scored by `absent_report`: whether its answer's confidence stays low
        if s.get("heldout_words"):
            groups["heldout_synonyms"].append(h)
            continue
        groups["overall"].append(h)
        # A query with several boxes is plural even where a dataset leaves out `target_kind`.
        groups[f"kind/{'plural' if is_plural(s) else s.get('target_kind', 'category')}"].append(h)
        groups[f"style/{s.get('style', 'unknown')}"].append(h)
        if "zero_shot" in s:
            # Real-photo sets mark objects whose category is none of the trained ones.
            groups["words/zero_shot" if s["zero_shot"] else "words/trained_categories"].append(h)
        if s.get("unseen"):
            # ... and those whose category neither a render nor a cut-out shows.
            groups["words/unseen"].append(h)
        multi = s.get("disambiguation", False) or is_plural(s)
        groups["instances/multi" if multi else "instances/single"].append(h)
        if s.get("disambiguation"):
            groups["disambiguation"].append(h)
            groups[f"disambiguation/needs_{s.get('needs', 'category')}"].append(h)
    # The trained-word twins of the held-out-synonym queries, for a like-for-like comparison.
    twins = {s["twin_of"] for s in samples if s.get("heldout_words") and s.get("twin_of")}
    ids = {s["id"]: i for i, s in enumerate(samples)}
    groups["heldout_synonyms/trained_word_twins"] = [hits[ids[t]] for t in twins if t in ids and ids[t] in hits]
    return {k: {"accuracy": sum(v) / len(v), "n": len(v)} for k, v in sorted(groups.items()) if v}


def markdown(report: dict) -> str:
    rows = ["| subset | accuracy@0.5 | n |", "|---|---|---|"]
    rows += [f"| {k} | {v['accuracy'] * 100:.1f}% | {v['n']} |" for k, v in report.items()]
    return "\n".join(rows) + "\n"


def paired_change(before: dict[str, bool], after: dict[str, bool]) -> dict:
    """Two models' hits on the same queries: accuracies, queries gained (wrong -> right) and lost,
    and the exact McNemar p-value (two-sided binomial test on the discordant pairs), which tells
    a real change from the noise of a small test set far better than two separate accuracies."""
    common = sorted(before.keys() & after.keys())
    if not common:
        raise ValueError("the two hit files share no query ids: were they measured on the same dataset?")
    gained = sum(after[k] and not before[k] for k in common)
    lost = sum(before[k] and not after[k] for k in common)
    d = gained + lost
    p = min(1.0, 2 * sum(math.comb(d, k) for k in range(min(gained, lost) + 1)) / 2**d) if d else 1.0

    def accuracy(hits: dict[str, bool]) -> float:
        return sum(hits[k] for k in common) / len(common)

    return {"n": len(common), "before": accuracy(before), "after": accuracy(after), "gained": gained, "lost": lost, "p_value": p}


def absent_report(samples: list[dict], scored: dict[int, tuple[bool, float]], confidence: Confidence) -> dict:
    """At the confidence threshold: the share of absent-object queries answered "not found" and
    the share of right answers to present-object queries that pass (the two a threshold trades)."""
    answers = [(h, z, is_absent(samples[i])) for i, (h, z) in scored.items()]
    row = precision_recall(answers, confidence, [confidence.min_confidence])[0]
    n_absent = sum(a for *_, a in answers)
    n_right = sum(h and not a for h, _, a in answers)
    present = [(h, z) for h, z, a in answers if not a]
    wrong = [z for h, z in present if not h]
    report = {}
    if present:
        # Accuracy at the bundle's own threshold: right and answered (not "not found").
        report["confidence/right_and_found"] = {"accuracy": sum(h and confidence.passes(z) for h, z in present) / len(present), "n": len(present)}
    if wrong:
        # The answers a robot would act on wrongly: wrong, yet confident enough to be given.
        report["confidence/wrong_answers_pass"] = {"accuracy": sum(confidence.passes(z) for z in wrong) / len(wrong), "n": len(wrong)}
    if n_absent:
        report["confidence/absent_not_found"] = {"accuracy": row["absent_not_found"], "n": n_absent}
    if n_right:
        report["confidence/right_answers_pass"] = {"accuracy": row["recall"], "n": n_right}
    return report


def evaluate(
    model: ZSGNet | OnnxModel, data: GroundingData, out: Path | None = None, voting: BoxVoting | None = BoxVoting(), plural: PluralUnion = PluralUnion(), confidence: Confidence | None = None
) -> dict:
    """The breakdown report (with `confidence`, also how its threshold treats absent-object queries
    and right answers); with `out`, also OUT.json, OUT.md and OUT.hits.json (query id -> hit,
    for paired comparisons of two models on the same queries) and OUT.scores.json (query id ->
    [hit, logit, absent], for calibration)."""
    scored = predict_scored(model, data, voting, plural=plural)
    hits = {i: h for i, (h, _) in scored.items()}
    report = breakdown(data.samples, hits)
    if confidence is not None:
        report.update(absent_report(data.samples, scored, confidence))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(report, indent=2) + "\n")
        out.with_suffix(".md").write_text(markdown(report))
        out.with_suffix(".hits.json").write_text(json.dumps({data.samples[i]["id"]: h for i, h in sorted(hits.items()) if not is_absent(data.samples[i])}) + "\n")
        out.with_suffix(".scores.json").write_text(json.dumps({data.samples[i]["id"]: [h, round(z, 5), is_absent(data.samples[i])] for i, (h, z) in sorted(scored.items())}) + "\n")
    return report
