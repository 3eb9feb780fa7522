"""The service's fine-tuning job in one command (`python -m zsg_train fewshot`): split captured
samples into training and held-out ones, score the serving bundle's graph on the held-out ones,
fine-tune its weights on the rest, re-make its graph at the serving precision, score that, and
say whether it is better: held-out queries gained against queries lost, paired. Progress
(stage, step, loss, rate, ETA) and the final report go to a JSON file, replaced atomically, that
the server reads and shows."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import checkpoint
from .data import GroundingData, Preprocess
from .evaluate import evaluate, paired_change
from .export import confidence_rule, decoding, write_bundle
from .onnx_model import OnnxModel
from .quantize import describe, write_quantized
from .train import TrainConfig, train
from .words import WordVectors


@dataclass
class Progress:
    """What the job is doing, as the server shows it."""

    stage: str
    step: int = 0
    steps: int = 0
    loss: float | None = None
    images_per_s: float | None = None
    eta_s: float | None = None
    message: str = ""
    report: dict | None = None
    started: float = field(default_factory=time.time)


def write_progress(path: Path, p: Progress) -> None:
    """Replaces `path` atomically: a reader sees the previous state or this one, never half."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(asdict(p)))
    os.replace(tmp, path)


@dataclass
class Split:
    """The captured samples, divided."""

    train: Path
    holdout: Path
    train_count: int
    holdout_count: int


def split(captures: Path, out: Path, holdout_every: int, named_holdout: Path | None = None) -> Split:
    """Every `holdout_every`-th sample (in id order) into OUT/holdout, the rest into OUT/train,
    each a dataset of its own with its frames copied (the capture set may change meanwhile).
    With `named_holdout` (a dataset the operator keeps for checking) every sample trains and the
    check runs on that set instead."""
    lines = (captures / "samples.jsonl").read_text().splitlines() if (captures / "samples.jsonl").exists() else []
    samples = sorted((json.loads(line) for line in lines if line.strip()), key=lambda s: s["id"])
    if named_holdout is not None:
        named = [line for line in (named_holdout / "samples.jsonl").read_text().splitlines() if line.strip()]
        if not samples or not named:
            raise ValueError(f"{len(samples)} captured samples, {len(named)} in the held-out set {named_holdout}: fine-tuning needs at least one of each")
        _copy(captures, out / "train", samples)
        return Split(out / "train", named_holdout, len(samples), len(named))
    held = [s for i, s in enumerate(samples) if i % holdout_every == holdout_every - 1]
    rest = [s for i, s in enumerate(samples) if i % holdout_every != holdout_every - 1]
    if not held or not rest:
        raise ValueError(f"{len(samples)} captured samples: fine-tuning needs at least {holdout_every} (every {holdout_every}th is held out to check the result)")
    _copy(captures, out / "train", rest)
    _copy(captures, out / "holdout", held)
    return Split(out / "train", out / "holdout", len(rest), len(held))


def _copy(captures: Path, d: Path, part: list[dict]) -> None:
    """`part` of the capture set as a dataset of its own in `d`, frames copied."""
    for s in part:
        for key in ("image", "depth"):
            if s.get(key):
                (d / s[key]).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(captures / s[key], d / s[key])
    d.mkdir(parents=True, exist_ok=True)
    (d / "samples.jsonl").write_text("".join(json.dumps(s) + "\n" for s in part))


# What the default bundle was trained on: rendered into every batch beside the captures, so that
# fine-tuning on a few samples does not forget the rest (the recipe of the model's few-shot
# experiment, models/zsg-lite-synth/README.md).
REPLAY_STYLES = "desk,kitchen,meeting-room,small-table"


def render_replay(out: Path, scenes: int, seed: int = 1002) -> Path:
    """`zsg synth` scenes of the trained styles (ZSG_BIN, or the repository's release binary)."""
    zsg = os.environ.get("ZSG_BIN", str(Path(__file__).resolve().parents[2] / "target" / "release" / "zsg"))
    args = [zsg, "synth", "--out", str(out), "--scenes", str(scenes), "--seed", str(seed), "--styles", REPLAY_STYLES, "--disambiguation", "0.5", "--split", "train", "--force"]
    subprocess.run(args, check=True, capture_output=True)
    return out


def score(bundle: Path, data: Path, out: Path, threads: int) -> dict[str, bool]:
    """Per-query hits of the bundle's graph (as the server runs it) on `data`."""
    m = json.loads((bundle / "manifest.json").read_text())
    pre = Preprocess.from_manifest(m)
    words = WordVectors.load(bundle, m["words"]["dim"])
    voting, plural = decoding(m)
    evaluate(OnnxModel(bundle, None, threads), GroundingData(data, pre, words), out, voting, plural, confidence_rule(m))
    return json.loads(out.with_name(out.name + ".hits.json").read_text())


def fewshot(
    bundle: Path,
    captures: Path,
    work: Path,
    steps: int,
    batch: int = 32,
    lr: float = 2e-4,
    holdout_every: int = 4,
    threads: int = 2,
    replay_scenes: int = 300,
    report: Callable[[Progress], None] = lambda p: None,
    holdout: Path | None = None,
) -> dict:
    """Runs the whole job in `work` (with `replay_scenes` rendered scenes of the trained styles
    mixed 1:1 into every batch; 0 for none; checked on `holdout` when given, else on held-out
    captures); returns the report (also the last progress)."""
    work.mkdir(parents=True, exist_ok=True)
    started = time.time()
    report(Progress("splitting", started=started))
    parts = split(captures, work / "data", holdout_every, holdout)
    report(Progress("scoring_before", steps=steps, started=started, message=f"{parts.holdout_count} held-out queries"))
    before = score(bundle, parts.holdout, work / "before", threads)
    m = json.loads((bundle / "manifest.json").read_text())
    pre = Preprocess.from_manifest(m)
    words = WordVectors.load(bundle, m["words"]["dim"])
    model, _ = checkpoint.load_model(bundle / "weights.pt")
    data = GroundingData(parts.train, pre, words)
    replay = GroundingData(render_replay(work / "replay", replay_scenes), pre, words) if replay_scenes else None
    per_image = max(1, round(len(data.samples) / max(1, data.image_count)))
    cfg = TrainConfig(steps=steps, images_per_batch=max(1, batch // per_image), queries_per_image=per_image, lr=lr, backbone_lr=lr / 10, warmup=min(10, steps), checkpoint_every=max(10, steps // 4))
    t0 = time.time()

    def on_step(step: int, loss: float, rate: float) -> None:
        eta = (time.time() - t0) / step * (steps - step) if step else None
        report(Progress("training", step, steps, loss, rate, eta, f"{parts.train_count} samples", started=started))

    train(model, data, work / "run", cfg, None, "cpu", replay, on_step)
    report(Progress("quantizing", steps, steps, started=started))
    tuned = work / "bundle"
    prov = dict(
        m.get("provenance", {}),
        finetuned_on=str(captures),
        finetune_steps=steps,
        finetune_samples=parts.train_count,
        finetune_heldout=parts.holdout_count,
        finetune_checked_on=str(holdout) if holdout else "held-out captures",
        finetune_replay=f"zsg synth --scenes {replay_scenes} --seed 1002 --styles {REPLAY_STYLES}" if replay_scenes else None,
    )
    write_bundle(model.cpu(), tuned, m["name"] + "-ft", pre, words, m["words"]["max_query_len"], prov, decoding(m)[1])
    calibration_said = carry_calibration(bundle, tuned)
    carry_composed(bundle, tuned, captures)
    precision = m.get("graph", {}).get("precision", "fp32")
    calibration = GroundingData(parts.train, pre, words) if precision == "int8" else None
    write_quantized(tuned, tuned, calibration, 160, precision, describe([parts.train]))
    report(Progress("scoring_after", steps, steps, started=started))
    after = score(tuned, parts.holdout, work / "after", threads)
    change = paired_change(before, after)
    better = change["gained"] > change["lost"]
    result = dict(change, better=better, bundle=str(tuned), train_samples=parts.train_count, calibration=calibration_said, seconds=round(time.time() - started, 1))
    verdict = (
        f"better: {change['gained']} held-out queries gained, {change['lost']} lost"
        if better
        else f"not better ({change['gained']} held-out queries gained, {change['lost']} lost): the serving model stays"
    )
    report(Progress("done", steps, steps, started=started, message=verdict, report=result))
    return result


def carry_calibration(bundle: Path, tuned: Path) -> str:
    """Copies the parent's confidence calibration into the fine-tuned bundle and says so, in the
    job's report and the bundle's provenance: the few held-out captures a job checks on are too
    few to refit a threshold on (a handful of answers, rarely a wrong or absent one), so the
    parent's rule is kept, read from the same kind of logits, and is not re-measured here."""
    m = json.loads((bundle / "manifest.json").read_text())
    t = json.loads((tuned / "manifest.json").read_text())
    rule = m.get("boxes", {}).get("confidence")
    if rule:
        t["boxes"]["confidence"] = rule
        said = (
            f"carried from {m['name']} unchanged, not refitted (threshold {rule['min_confidence']}): the held-out captures are too few to calibrate on; the composed route's calibration is carried too"
        )
    else:
        said = f"none: {m['name']} has no calibration, so neither has this bundle (min_confidence is refused)"
    t.setdefault("provenance", {})["calibration"] = said
    (tuned / "manifest.json").write_text(json.dumps(t, indent=2) + "\n")
    return said


def carry_composed(bundle: Path, tuned: Path, captures: Path | None = None) -> None:
    """Copies the composed route (its manifest section and the files it names: detector, lexicon,
    gate, trunk, classifier, bank) from `bundle` into the fine-tuned bundle `tuned`: fine-tuning changes the
    ZSG network only, and the route must keep answering photographs after the swap. The examples
    the server was taught (`bank.json` beside the captures) join the bundle's bank."""
    composed = json.loads((bundle / "manifest.json").read_text()).get("composed")
    if not composed:
        return
    for key in ("detector", "lexicon", "gate", "bank"):
        if composed.get(key):
            shutil.copyfile(bundle / composed[key], tuned / composed[key])
    for part in ("trunk", "classifier"):
        if composed.get(part):
            name = composed[part]["file"]
            try:
                # The largest files, which never change: a link where the disk allows.
                os.link(bundle / name, tuned / name)
            except OSError:
                shutil.copyfile(bundle / name, tuned / name)
    taught = captures / "bank.json" if captures else None
    if composed.get("bank") and taught and taught.exists():
        own = json.loads((tuned / composed["bank"]).read_text())
        extra = json.loads(taught.read_text())
        seen = {(e["source"], e["noun"]) for e in own["examples"]}
        own["examples"] += [e for e in extra["examples"] if (e["source"], e["noun"]) not in seen]
        (tuned / composed["bank"]).write_text(json.dumps(own) + "\n")
    t = json.loads((tuned / "manifest.json").read_text())
    t["composed"] = composed
    (tuned / "manifest.json").write_text(json.dumps(t, indent=2) + "\n")
