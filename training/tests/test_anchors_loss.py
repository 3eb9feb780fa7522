"""Anchors, matching and loss, against hand-computed values (the same cases as the Rust tests)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from zsg_train.anchors import BoxVoting, PluralUnion, assign, create_anchors, decode, encode, iou, match, plural_union, vote
from zsg_train.data import NO_BOX, Batch, concat
from zsg_train.loss import focal_loss, zsg_loss


def test_anchors_by_hand_on_a_2x2_map() -> None:
    a = create_anchors([(2, 2), (1, 1)])
    assert a.shape == (45, 4)
    h, w = math.sqrt(0.5), 1 / math.sqrt(0.5)
    assert torch.allclose(a[0], torch.tensor([-0.5 - h / 2, -0.5 - w / 2, -0.5 + h / 2, -0.5 + w / 2]))
    assert torch.allclose(a[3], torch.tensor([-1.0, -1.0, 0.0, 0.0]))
    assert torch.allclose(a[12], torch.tensor([-1.0, 0.0, 0.0, 1.0]))
    assert torch.allclose(a[39], torch.tensor([-1.0, -1.0, 1.0, 1.0]))
    assert torch.allclose(create_anchors([(2, 2)], anchor_scale=2.0)[3], torch.tensor([-1.5, -1.5, 0.5, 0.5]))


def test_encode_decode_round_trip_and_by_hand() -> None:
    anc = torch.tensor([[-1.0, -1.0, 0.0, 0.0]])
    d = decode(anc, torch.tensor([[0.5, 0.5, math.log(2), 0.0]]))
    assert torch.allclose(d, torch.tensor([[-1.0, -0.5, 1.0, 0.5]]))
    boxes = torch.tensor([[-0.3, -0.2, 0.4, 0.1]])
    assert torch.allclose(decode(anc, encode(anc, boxes)), boxes, atol=1e-6)


def test_matching_takes_iou_half_and_always_the_best_anchor() -> None:
    anchors = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.0, 0.5, 1.0, 1.5], [0.5, 0.5, 0.9, 0.9]])
    assert abs(float(iou(anchors[:1], anchors[1:2])[0, 0]) - 1 / 3) < 1e-6
    pos = match(anchors, torch.tensor([[0.0, 0.05, 1.0, 1.05]]))
    assert pos.tolist() == [[True, False, False]]
    # A tiny box overlaps nothing at 0.5, yet its best anchor is positive.
    pos = match(anchors, torch.tensor([[0.55, 0.55, 0.85, 0.85]]))
    assert pos.tolist() == [[False, False, True]]


def test_matching_several_boxes_gives_each_its_best_anchor_and_its_own_target() -> None:
    anchors = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.0, 0.5, 1.0, 1.5], [0.5, 0.5, 0.9, 0.9], [-1.0, -1.0, -0.5, -0.5]])
    gts = torch.tensor([[[0.0, 0.05, 1.0, 1.05], [0.55, 0.55, 0.85, 0.85], [0.0, 0.0, 0.0, 0.0]]])
    valid = torch.tensor([[True, True, False]])
    pos, gt = assign(anchors, gts, valid)
    # The padded box is no target: anchor 3 (its place, if it counted) stays negative.
    assert pos.tolist() == [[True, False, True, False]]
    assert torch.equal(gt[0, 0], gts[0, 0]) and torch.equal(gt[0, 2], gts[0, 1])
    # One box per query: the same as `match`.
    one = assign(anchors, gts[:, 1:2], valid[:, :1])[0]
    assert torch.equal(one, match(anchors, gts[0, 1:2]))


def test_plural_union_matches_the_shared_cases() -> None:
    """The same cases as the server's decoder test (tests/data/plural_union_cases.json)."""
    cases = json.loads((Path(__file__).resolve().parents[2] / "tests" / "data" / "plural_union_cases.json").read_text())["cases"]
    assert len(cases) >= 4
    for c in cases:
        t = torch.tensor(c["candidates"], dtype=torch.float64)
        voting = BoxVoting(**c["voting"]) if c["voting"] else None
        got = plural_union(t[:, 1:], torch.logit(t[:, 0]), PluralUnion(c["min_score"], c["nms_iou"], c["max_boxes"]), voting)
        assert torch.allclose(got, torch.tensor(c["expected"], dtype=torch.float64), atol=1e-5), c["why"]


def test_focal_loss_is_small_when_right_and_large_when_wrong() -> None:
    t = torch.tensor([1.0, 0.0, 0.0])
    right = focal_loss(torch.tensor([6.0, -6.0, -6.0]), t)
    wrong = focal_loss(torch.tensor([-6.0, 6.0, 6.0]), t)
    assert right < 0.01 < wrong
    # Focal weighting: an easy negative counts far less than with plain cross-entropy.
    easy = focal_loss(torch.tensor([-3.0]), torch.tensor([0.0]))
    ce = torch.nn.functional.binary_cross_entropy_with_logits(torch.tensor([-3.0]), torch.tensor([0.0]))
    assert easy < 0.01 * ce


def test_zsg_loss_decreases_under_gradient_steps() -> None:
    anchors = create_anchors([(4, 4)])
    gt = torch.tensor([[-0.5, -0.5, 0.1, 0.2]])
    att = torch.zeros(1, anchors.shape[0], 1, requires_grad=True)
    reg = torch.zeros(1, anchors.shape[0], 4, requires_grad=True)
    opt = torch.optim.SGD([att, reg], lr=0.5)
    first = None
    for _ in range(30):
        loss, _ = zsg_loss(att, reg, anchors, gt)
        first = first if first is not None else float(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.5 * first


def test_concat_keeps_each_query_with_its_own_image() -> None:
    a = Batch(torch.zeros(2, 3, 4, 4), torch.ones(3, 2, 5), torch.tensor([2, 1, 2]), torch.tensor([0, 0, 1]), torch.zeros(3, 4), [0, 1, 2], torch.ones(3, 1, 4), torch.tensor([False, False, True]))
    b = Batch(torch.ones(1, 3, 4, 4), torch.full((2, 4, 5), 2.0), torch.tensor([4, 3]), torch.tensor([0, 0]), torch.ones(2, 4), [7, 8], torch.full((2, 3, 4), 2.0), torch.tensor([True, False]))
    c = concat(a, b)
    assert c.images.shape == (3, 3, 4, 4) and c.qvec.shape == (5, 4, 5)
    # Object boxes padded with empty ones to the most any query has.
    assert c.instances.shape == (5, 3, 4) and c.instances[0, 1:].abs().sum() == 0 and c.instances[3].eq(2).all()
    assert c.plural.tolist() == [False, False, True, True, False]
    assert c.owner.tolist() == [0, 0, 1, 2, 2] and c.qlens.tolist() == [2, 1, 2, 4, 3]
    assert c.qvec[0, 2:].abs().sum() == 0 and c.qvec[3].eq(2).all() and c.sample_ids == [0, 1, 2, 7, 8]


def test_box_decoding_matches_the_shared_cases() -> None:
    """The same cases as the server's decoder (tests/data/box_decode_cases.json): non-zero and
    extreme regression values, size logits clamped as the server clamps them."""
    cases = json.loads((Path(__file__).resolve().parents[2] / "tests" / "data" / "box_decode_cases.json").read_text())["cases"]
    assert len(cases) >= 4 and any(max(abs(v) for v in c["regression"]) > 10 for c in cases)
    for c in cases:
        got = decode(torch.tensor([c["anchor"]], dtype=torch.float64), torch.tensor([c["regression"]], dtype=torch.float64))[0]
        want = torch.tensor(c["expected"], dtype=torch.float64)
        assert torch.isfinite(got).all() and torch.allclose(got, want, rtol=1e-5, atol=1e-5), (c["why"], got, want)


def test_box_voting_matches_the_shared_cases() -> None:
    """The same cases as the server's decoder test (tests/data/box_vote_cases.json)."""
    cases = json.loads((Path(__file__).resolve().parents[2] / "tests" / "data" / "box_vote_cases.json").read_text())["cases"]
    assert len(cases) >= 3
    for c in cases:
        t = torch.tensor(c["candidates"], dtype=torch.float64)
        got = vote(t[:, 1:], torch.logit(t[:, 0]), BoxVoting(c["min_iou"], c["top"]))
        assert torch.allclose(got, torch.tensor(c["expected"], dtype=torch.float64), atol=1e-5), c["why"]
    # Without voting the answer is the top box itself.
    t = torch.tensor(cases[0]["candidates"], dtype=torch.float64)
    assert torch.equal(vote(t[:, 1:], t[:, 0], None), t[0, 1:])


def test_a_query_naming_nothing_has_no_positive_and_its_loss_pushes_every_score_down() -> None:
    anchors = create_anchors([(4, 4)], 2.0)
    present = torch.tensor([[-0.5, -0.5, 0.5, 0.5]])
    gts = torch.cat([present, torch.tensor([NO_BOX])])  # the second query names nothing there
    valid = (gts[..., 2:] > gts[..., :2]).all(-1)[:, None]
    pos, _ = assign(anchors, gts[:, None], valid)
    assert pos[0].any() and not pos[1].any()
    att = torch.zeros(2, anchors.shape[0], 1, requires_grad=True)
    loss, _ = zsg_loss(att, torch.zeros(2, anchors.shape[0], 4), anchors, gts)
    loss.backward()
    assert (att.grad[1] > 0).all(), "descending the loss lowers every score of the absent query"
