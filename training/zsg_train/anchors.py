"""Anchors and box coding in the upstream ZSGNet convention.

Boxes are (y1, x1, y2, x2) normalised to [-1, 1]. Each feature-map cell holds 9 anchors from
ratios {1/2, 1, 2} x scales {1, 2^(1/3), 2^(2/3)} (ratio outer, scale inner); an anchor of
scale s and ratio r has (height, width) = anchor_scale * (s*sqrt(r), s/sqrt(r)) * (2/h, 2/w).
Order: level by level, then row, column, anchor. Regression: centre += size * t_c,
size = anchor_size * exp(t_s), (y, x) order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .formats import AnchorSpec

RATIOS = (0.5, 1.0, 2.0)
SCALES = (1.0, 2 ** (1 / 3), 2 ** (2 / 3))


def grid_centres(h: int, w: int) -> torch.Tensor:
    """Cell centres (y, x) in [-1, 1], row-major, [h*w, 2]."""
    ys = torch.linspace(-1 + 1 / h, 1 - 1 / h, h) if h > 1 else torch.zeros(1)
    xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w) if w > 1 else torch.zeros(1)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gy.reshape(-1), gx.reshape(-1)], 1)


def create_anchors(sizes: list[tuple[int, int]], anchor_scale: float = 1.0) -> torch.Tensor:
    """All anchors as (y1, x1, y2, x2), [A, 4], for feature maps of `sizes`."""
    spec = AnchorSpec(ratios=list(RATIOS), scales=list(SCALES), anchor_scale=anchor_scale, feature_maps=[list(x) for x in sizes], per_cell=len(RATIOS) * len(SCALES))
    return anchors_from_spec(spec)


def anchors_from_spec(spec: AnchorSpec) -> torch.Tensor:
    """All anchors of a manifest's layout, generated as the server generates them from it."""
    aspects = torch.tensor([[s * math.sqrt(r), s / math.sqrt(r)] for r in spec.ratios for s in spec.scales])
    assert aspects.shape[0] == spec.per_cell, "per_cell must be len(ratios) * len(scales)"
    out = []
    for h, w in spec.feature_maps:
        hw = spec.anchor_scale * aspects * torch.tensor([2 / h, 2 / w])
        c = grid_centres(h, w)
        n, a = c.shape[0], hw.shape[0]
        out.append(cthw2tlbr(torch.cat([c[:, None, :].expand(n, a, 2), hw[None].expand(n, a, 2)], 2).reshape(-1, 4)))
    return torch.cat(out, 0)


def cthw2tlbr(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], -1)


def tlbr2cthw(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([(b[..., :2] + b[..., 2:]) / 2, b[..., 2:] - b[..., :2]], -1)


def encode(anchors: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Regression targets of `boxes` relative to `anchors` (both tlbr, broadcastable)."""
    a, b = tlbr2cthw(anchors), tlbr2cthw(boxes)
    return torch.cat([(b[..., :2] - a[..., :2]) / a[..., 2:], torch.log(b[..., 2:] / a[..., 2:])], -1)


# Size logits are clamped before exp, as the server clamps them: an extreme output stays finite.
MAX_SIZE_LOGIT = 10.0


def decode(anchors: torch.Tensor, reg: torch.Tensor) -> torch.Tensor:
    """Boxes (tlbr) from anchors and regression values."""
    a = tlbr2cthw(anchors)
    size = a[..., 2:] * torch.exp(reg[..., 2:].clamp(-MAX_SIZE_LOGIT, MAX_SIZE_LOGIT))
    return cthw2tlbr(torch.cat([a[..., :2] + a[..., 2:] * reg[..., :2], size], -1))


def iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of tlbr boxes [N, 4] x [M, 4] -> [N, M]."""
    tl = torch.maximum(a[:, None, :2], b[None, :, :2])
    br = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (br - tl).clamp(min=0).prod(-1)
    area = lambda x: (x[:, 2:] - x[:, :2]).clamp(min=0).prod(-1)
    return inter / (area(a)[:, None] + area(b)[None, :] - inter + 1e-9)


@dataclass(frozen=True)
class BoxVoting:
    """Box voting (Gidaris & Komodakis 2015): the answer box becomes the score-weighted mean of
    the `top` strongest candidates overlapping it by IoU >= `min_iou` (itself included). Chosen
    on the natural-mix validation set (+0.7 points, all on plural queries, whose union boxes one
    anchor regresses least well). The bundle manifest records it (`boxes.voting`)."""

    min_iou: float = 0.5
    top: int = 5


def vote(boxes: torch.Tensor, logits: torch.Tensor, voting: BoxVoting | None, which: int = 0) -> torch.Tensor:
    """Box `which` of `boxes` [K, 4] (sorted by `logits` [K], strongest first), refined by `voting`
    with all of them as candidates."""
    if voting is None:
        return boxes[which]
    near = (iou(boxes[which : which + 1], boxes)[0] >= voting.min_iou).nonzero()[: voting.top, 0]
    w = torch.sigmoid(logits[near])
    return (boxes[near] * w[:, None]).sum(0) / w.sum()


@dataclass(frozen=True)
class PluralUnion:
    """How a model that finds a plural query's objects one by one answers one: the union of the
    boxes left by non-maximum suppression (IoU `nms_iou`, as the server's decoder) that score at
    least `min_score` (the strongest always), each refined by box voting first. Applies when the
    model's plurality output says the query is plural; the bundle manifest records it
    (`boxes.plural`)."""

    min_score: float = 0.3
    nms_iou: float = 0.4
    max_boxes: int = 10


def nms(boxes: torch.Tensor, iou_threshold: float, top_k: int) -> list[int]:
    """Greedy non-maximum suppression over `boxes` [N, 4] sorted strongest first (as the server's
    decoder): indices of the kept ones, at most `top_k`, skipping overlaps above `iou_threshold`."""
    keep: list[int] = []
    ious = iou(boxes, boxes)
    for i in range(boxes.shape[0]):
        if len(keep) == top_k:
            break
        if all(float(ious[i, j]) <= iou_threshold for j in keep):
            keep.append(i)
    return keep


def plural_union(boxes: torch.Tensor, logits: torch.Tensor, rule: PluralUnion, voting: BoxVoting | None) -> torch.Tensor:
    """The answer to a plural query from candidate `boxes` [N, 4] sorted by `logits` [N]."""
    probs = torch.sigmoid(logits)
    kept = [i for n, i in enumerate(nms(boxes, rule.nms_iou, rule.max_boxes)) if n == 0 or float(probs[i]) >= rule.min_score]
    parts = torch.stack([vote(boxes, logits, voting, i) for i in kept])
    return torch.cat([parts[:, :2].min(0).values, parts[:, 2:].max(0).values])


def match(anchors: torch.Tensor, gt: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """Positive-anchor mask [B, A] for one gt box per sample [B, 4]: IoU >= threshold, plus the best."""
    return assign(anchors, gt[:, None, :], torch.ones(gt.shape[0], 1, dtype=torch.bool), threshold)[0]


def assign(anchors: torch.Tensor, gts: torch.Tensor, valid: torch.Tensor, threshold: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """Upstream's matching for several gt boxes per sample (gts [B, K, 4], `valid` [B, K] marks the
    real ones): an anchor is positive at IoU >= threshold with any of them, and each gt's best
    anchor is positive too. Returns the mask [B, A] and each anchor's gt (its best overlap) [B, A, 4]."""
    b, k, _ = gts.shape
    ious = iou(gts.reshape(-1, 4), anchors).view(b, k, -1)
    ious = torch.where(valid[..., None], ious, torch.full_like(ious, -1.0))
    best, which = ious.max(1)  # over gts: [B, A]
    pos = best >= threshold
    top = ious.argmax(2)  # each gt's best anchor: [B, K]
    rows = torch.arange(b, device=gts.device)[:, None].expand(b, k)
    pos[rows[valid], top[valid]] = True
    # An anchor made positive as a gt's best takes that gt even if another overlaps it more.
    which[rows[valid], top[valid]] = torch.arange(k, device=gts.device)[None].expand(b, k)[valid]
    return pos, gts.gather(1, which[..., None].expand(-1, -1, 4))
