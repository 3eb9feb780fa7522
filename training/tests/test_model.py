"""The network: shapes, anchor count, and query lengths honoured exactly (padding is inert)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from zsg_train.anchors import create_anchors
from zsg_train.model import ModelConfig, ZSGNet
from zsg_train.words import tokenize

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("language", ["lstm", "transformer"])
def test_padding_past_qlens_does_not_change_outputs(language: str) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(image_size=96, language=language)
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
