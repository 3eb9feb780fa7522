"""The network: shapes, anchor count, and query lengths honoured exactly (padding is inert)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from zsg_train.anchors import create_anchors
from zsg_train.model import ModelConfig, Relations, ZSGNet, grow
from zsg_train.words import tokenize

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("language,relations", [("lstm", True), ("transformer", False)])
def test_padding_past_qlens_does_not_change_outputs(language: str, relations: bool) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(image_size=96, language=language, relations=relations)
    m = ZSGNet(cfg, pretrained=False).eval()
    img = torch.randn(2, 3, 96, 96)
    q = torch.randn(2, 6, 50)
    lens = torch.tensor([2, 6])
    with torch.no_grad():
        a1, b1 = m(img, q, lens)
        q2 = q.clone()
        q2[0, 2:] = 9.0  # garbage past the first query's length
        a2, b2 = m(img, q2, lens)
        a3, _ = m(img, q[:, :2], torch.tensor([2, 2]))
    assert torch.equal(a1, a2) and torch.equal(b1, b2)
    assert a1.shape == (2, create_anchors(cfg.feature_sizes()).shape[0], 1) and b1.shape[-1] == 4
    # Truncating the padding away gives the same first-row output too.
    assert torch.allclose(a1[0], a3[0], atol=1e-6)


def test_pretrained_backbone_loads_strictly_and_outputs_three_levels() -> None:
    m = ZSGNet(ModelConfig(), pretrained=True).eval()
    feats = m.backbone(torch.zeros(1, 3, 300, 300))
    assert {k: tuple(v.shape[-2:]) for k, v in feats.items()} == {3: (38, 38), 4: (19, 19), 5: (10, 10)}


def test_shared_tokenizer_cases() -> None:
    for c in json.loads((ROOT / "tests" / "data" / "tokenizer_cases.json").read_text(encoding="utf-8")):
        assert tokenize(c["text"]) == c["tokens"]


def test_relations_report_where_the_selected_objects_lie() -> None:
    """Two 'objects' (channel 0) in a 6x8 map: shares left/right/above/below of each cell."""
    rel = Relations(ch=4, lang_dim=3, maps=1)
    with torch.no_grad():
        rel.select.weight.zero_()
        rel.select.bias.copy_(torch.tensor([10.0, 0, 0, 0]))  # x sqrt(4): logit 20 on objects
        rel.bias.weight.zero_()
        rel.bias.bias.fill_(-10.0)
    vis = torch.zeros(1, 4, 6, 8)
    vis[0, 1] = 1.0
    for y, x in [(2, 1), (4, 5)]:
        vis[0, :, y, x] = torch.tensor([1.0, 0, 0, 0])
    out = rel(vis, torch.zeros(1, 3))[0]  # [left, right, above, below, near, map]
    assert out.shape == (6, 6, 8)
    left, right, above, below, near, m = out
    assert m[2, 1] > 0.99 and m[0, 0] < 0.01
    assert torch.allclose(left[0, 3], torch.tensor(0.5), atol=1e-2) and torch.allclose(right[0, 3], torch.tensor(0.5), atol=1e-2)
    assert torch.allclose(right[5, 0], torch.tensor(1.0), atol=1e-2) and left[5, 0] < 0.01
    # An object's own column/row is not to its left/right/above/below.
    assert left[4, 5] > 0.49 and right[4, 5] < 0.01 and above[4, 5] > 0.49 and below[4, 5] < 0.01
    assert torch.allclose(below[0, 0], torch.tensor(1.0), atol=1e-2)
    # Near: the objects inside each cell's 5x5 window, the cell itself excluded.
    assert torch.allclose(near[3, 3], torch.tensor(1.0), atol=1e-2) and torch.allclose(near[5, 6], torch.tensor(0.5), atol=1e-2)
    assert near[4, 5] < 0.01 and near[0, 7] < 0.01


def test_grow_keeps_outputs_exactly() -> None:
    torch.manual_seed(1)
    old = ZSGNet(ModelConfig(image_size=96), pretrained=False).eval()
    new = grow(old, ModelConfig(image_size=96, relations=True)).eval()
    img, q, lens = torch.randn(2, 3, 96, 96), torch.randn(2, 4, 50), torch.tensor([4, 2])
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(old(img, q, lens), new(img, q, lens)))
    with pytest.raises(ValueError, match="cannot grow"):
        grow(new, ModelConfig(image_size=96, relations=False, fpn_channels=64))


def test_grow_by_a_level_keeps_the_old_anchors_outputs() -> None:
    torch.manual_seed(2)
    old_cfg = ModelConfig(image_size=96, relations=True)
    old = ZSGNet(old_cfg, pretrained=False).eval()
    new_cfg = ModelConfig(image_size=96, relations=True, levels=[3, 4, 5, 6])
    new = grow(old, new_cfg).eval()
    img, q, lens = torch.randn(2, 3, 96, 96), torch.randn(2, 4, 50), torch.tensor([4, 3])
    n_old = create_anchors(old_cfg.feature_sizes()).shape[0]
    with torch.no_grad():
        (a0, b0), (a1, b1) = old(img, q, lens), new(img, q, lens)
    assert a1.shape[1] == create_anchors(new_cfg.feature_sizes()).shape[0] > n_old
    assert torch.equal(a0, a1[:, :n_old]) and torch.equal(b0, b1[:, :n_old])
