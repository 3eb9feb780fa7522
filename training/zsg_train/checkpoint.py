"""Checkpoints: model config + weights (+ optimiser and step when training), atomically written."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from .model import ModelConfig, ZSGNet


def save(path: Path, model: ZSGNet, **extra) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"config": model.cfg.to_dict(), "model": model.state_dict(), **extra}, tmp)
    os.replace(tmp, path)


def load_model(path: Path, half_ok: bool = True) -> tuple[ZSGNet, dict]:
    """A model from a checkpoint or a bundle's weights.pt (fp16 weights are cast back)."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    model = ZSGNet(ModelConfig(**ck["config"]), pretrained=False)
    sd = {k: v.float() if v.is_floating_point() else v for k, v in ck["model"].items()}
    model.load_state_dict(sd)
    return model, ck
