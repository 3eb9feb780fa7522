"""ZSGNet loss: sigmoid focal loss (alpha 0.25, gamma 2) over all anchors, normalised by the
number of positives, plus smooth-L1 on the regression of positive anchors; for a model with a
plurality output also its binary cross-entropy."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .anchors import assign, encode


def focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    a_t = alpha * targets + (1 - alpha) * (1 - targets)
    return (a_t * (1 - p_t) ** gamma * ce).sum()


def zsg_loss(att: torch.Tensor, reg: torch.Tensor, anchors: torch.Tensor, gts: torch.Tensor, valid: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """att [B, A, 1], reg [B, A, 4], anchors [A, 4], gts [B, 4] (one box per query) or [B, K, 4]
    with `valid` [B, K] marking the real ones (tlbr in [-1, 1]). A query without a real box (it
    names nothing in the image) has no positive anchor: every score is pushed down."""
    if gts.dim() == 2:
        gts = gts[:, None, :]
        valid = (gts[..., 2:] > gts[..., :2]).all(-1)
    assert valid is not None, "several boxes per query need their `valid` mask"
    pos, gt = assign(anchors, gts, valid)
    n_pos = pos.sum().clamp(min=1).float()
    cls = focal_loss(att[..., 0], pos.float()) / n_pos
    tgt = encode(anchors[None].expand(gt.shape[0], -1, -1), gt)
    box = F.smooth_l1_loss(reg[pos], tgt[pos], reduction="sum") / n_pos
    return cls + box, {"cls": float(cls.detach()), "box": float(box.detach())}


def plurality_loss(logits: torch.Tensor, plural: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of the plurality logits [B] against whether each query is plural."""
    return F.binary_cross_entropy_with_logits(logits, plural.float())
