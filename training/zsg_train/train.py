"""Training and few-shot fine-tuning: resumable, with a progress bar showing loss and rate.

Adam with linear warm-up; the backbone learns at a tenth of the rate of the rest and keeps its
BatchNorm frozen (or is frozen whole: about 2x faster on a CPU, for continuing a trained model).
The backbone runs once per image, the head once per query on it."""

from __future__ import annotations

import math
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from . import checkpoint
from .anchors import create_anchors
from .data import GroundingData, batches, concat
from .evaluate import evaluate
from .loss import plurality_loss, zsg_loss
from .model import ModelConfig, ZSGNet, freeze_backbone_bn


@dataclass
class TrainConfig:
    steps: int = 20000
    images_per_batch: int = 8
    queries_per_image: int = 3
    lr: float = 1e-3
    backbone_lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup: int = 300
    decay_from: float = 0.75  # cosine decay to 10% over the last quarter
    checkpoint_every: int = 250
    eval_every: int = 0
    seed: int = 0
    freeze_backbone: bool = False
    plural_weight: float = 1.0  # odds of drawing an image holding a plural query (and the plural in it)
    visual_dropout: float = 0.0  # share of queries trained with their visual features withheld


def lr_factor(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    start = int(cfg.steps * cfg.decay_from)
    if step < start:
        return 1.0
    p = (step - start) / max(1, cfg.steps - start)
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p))


def train(
    model: ZSGNet,
    data: GroundingData,
    run: Path,
    cfg: TrainConfig,
    val: dict[str, GroundingData] | None = None,
    device: str = "cpu",
    replay: GroundingData | None = None,
    on_step: Callable[[int, float, float], None] | None = None,
) -> ZSGNet:
    """Train `model` on `data` for `cfg.steps` steps (resuming from RUN/checkpoint.pt). Every
    `cfg.eval_every` steps each `val` set (by name) is evaluated and the checkpoint kept as
    RUN/checkpoint_step{N}.pt, so that the one to export can be chosen afterwards. With
    `replay`, every batch also holds as many images again from it: fine-tuning on a few samples
    then adapts to them without forgetting what the model could do."""
    run.mkdir(parents=True, exist_ok=True)
    ck_path = run / "checkpoint.pt"
    torch.manual_seed(cfg.seed)
    freeze_backbone_bn(model)
    if cfg.freeze_backbone:
        model.backbone.requires_grad_(False)
    # Denormal floats (tiny gradients and Adam moments) are orders of magnitude slower on x86.
    torch.set_flush_denormal(True)
    # Channels-last convolutions are about 20% faster on CPU (oneDNN); weights stay the same.
    memory_format = torch.channels_last if device == "cpu" else torch.contiguous_format
    model.to(device, memory_format=memory_format)
    opt = torch.optim.Adam(model.trainable_groups(cfg.lr, cfg.backbone_lr), weight_decay=cfg.weight_decay)
    base_lrs = [g["lr"] for g in opt.param_groups]
    step = 0
    if ck_path.exists():
        model_ck, ck = checkpoint.load_model(ck_path)
        model.load_state_dict(model_ck.state_dict())
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        print(f"resumed {ck_path} at step {step}")
    anchors = create_anchors(model.cfg.feature_sizes(), model.cfg.anchor_scale).to(device)
    rng = random.Random(cfg.seed * 1_000_003 + step)
    stream = batches(data, cfg.images_per_batch, rng, augment=True, queries_per_image=cfg.queries_per_image, plural_weight=cfg.plural_weight)
    replayed = batches(replay, cfg.images_per_batch, rng, augment=True, queries_per_image=cfg.queries_per_image, plural_weight=cfg.plural_weight) if replay else None
    model.train()
    model.visual_dropout = cfg.visual_dropout
    freeze_backbone_bn(model)
    bar = tqdm(total=cfg.steps, initial=step, dynamic_ncols=True, mininterval=5)
    seen, t0, ema = 0, time.time(), None
    with open(run / "log.tsv", "a") as log:
        while step < cfg.steps:
            b = next(stream)
            if replayed is not None:
                b = concat(b, next(replayed))
            for g, base in zip(opt.param_groups, base_lrs):
                g["lr"] = base * lr_factor(step, cfg)
            images = b.images.to(device).contiguous(memory_format=memory_format)
            tokens = b.tokens.to(device) if b.tokens is not None else None
            heat = b.heat.to(device) if b.heat is not None else None
            feats = [f[b.owner.to(device)] for f in model.visual(images, tokens, heat)]
            lang = model.sentence(b.qvec.to(device), b.qlens.to(device))
            att, reg = model.fuse_and_score(feats, lang, model.class_weights(b.qvec.to(device)))
            if model.plurality is None:
                loss, parts = zsg_loss(att, reg, anchors, b.targets.to(device))
            else:
                # Each object of a plural query is a target of its own.
                loss, parts = zsg_loss(att, reg, anchors, b.instances.to(device), b.instance_mask().to(device))
                plural = plurality_loss(model.plural_logit(lang), b.plural.to(device))
                loss, parts = loss + plural, dict(parts, plural=float(plural.detach()))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            seen += b.images.shape[0]
            value = float(loss.detach())
            ema = value if ema is None else 0.98 * ema + 0.02 * value
            rate = seen / (time.time() - t0)
            bar.set_postfix(loss=f"{ema:.3f}", cls=f"{parts['cls']:.3f}", box=f"{parts['box']:.3f}", img_s=f"{rate:.1f}", refresh=False)
            bar.update(1)
            log.write(f"{step}\t{value:.4f}\t{parts['cls']:.4f}\t{parts['box']:.4f}\t{rate:.2f}\n")
            if on_step is not None:
                on_step(step, ema, rate)
            evaluating = bool(val) and cfg.eval_every > 0 and step % cfg.eval_every == 0
            if step % cfg.checkpoint_every == 0 or step == cfg.steps or evaluating:
                checkpoint.save(ck_path, model, optimizer=opt.state_dict(), step=step)
                log.flush()
            if evaluating:
                shutil.copyfile(ck_path, run / f"checkpoint_step{step}.pt")
                for name, vset in val.items():
                    r = evaluate(model, vset, run / f"eval_{name}_step{step}")
                    print(
                        f"\nstep {step} {name}: "
                        + ", ".join(
                            f"{k} {v['accuracy']:.3f}" for k, v in r.items() if k in ("overall", "disambiguation", "disambiguation/needs_colour", "disambiguation/needs_position", "words/zero_shot")
                        )
                    )
                model.train()
                freeze_backbone_bn(model)
    bar.close()
    return model.eval()


def new_model(
    config: str, language: str = "lstm", relations: bool | None = None, levels: list[int] | None = None, plural_instances: bool = False, backbone: str | None = None, class_cues: bool = False
) -> ZSGNet:
    cfg = {"lite": ModelConfig.lite, "paper": ModelConfig.paper, "dinov2": ModelConfig.dinov2}[config]()
    if backbone:
        cfg.backbone = backbone
    cfg.language = language
    cfg.plural_instances = plural_instances or cfg.plural_instances
    cfg.class_cues = class_cues
    if relations is not None:
        cfg.relations = relations
    if levels:
        cfg.levels = levels
    return ZSGNet(cfg, pretrained=True)
