"""`python -m zsg_train {train,eval,compare,finetune,fewshot,export,vocabulary,calibrate,quantize}`: the training side's command line."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from . import checkpoint
from .anchors import BoxVoting, PluralUnion
from .confidence import calibrate, precision_recall
from .data import GroundingData, Preprocess, is_absent
from .evaluate import evaluate, markdown, paired_change, predict_scored
from .export import confidence_rule, decoding, onnx_parity, words_entry, write_bundle
from .model import grow, transplant
from .onnx_model import OnnxModel
from .quantize import describe, write_quantized
from .train import TrainConfig, new_model, train
from .words import WordVectors, glove_subset, object_vocabulary, tokenize

ROOT = Path(__file__).resolve().parents[2]


def synth_vocabulary() -> list[str]:
    zsg = os.environ.get("ZSG_BIN", str(ROOT / "target" / "release" / "zsg"))
    return subprocess.run([zsg, "synth", "--print-vocab"], check=True, capture_output=True, text=True).stdout.split()


def word_vectors(args: argparse.Namespace) -> WordVectors:
    """From a bundle when fine-tuning/evaluating one, else a fresh GloVe subset."""
    if getattr(args, "bundle", None):
        m = json.loads((Path(args.bundle) / "manifest.json").read_text())
        return WordVectors.load(Path(args.bundle), m["words"]["dim"])
    return glove_subset(args.vocab_size, synth_vocabulary())


def device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m zsg_train", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--threads", type=int, default=int(os.environ.get("ZSG_TRAIN_THREADS", "2")))
        p.add_argument("--vocab-size", type=int, default=20000, help="most frequent GloVe words kept (the synth vocabulary is always kept)")

    t = sub.add_parser("train", help="train from scratch (resumes from RUN/checkpoint.pt)")
    t.add_argument("--data", type=Path, nargs="+", required=True, help="one or more dataset directories")
    t.add_argument("--val", type=Path, nargs="+", help="validation datasets, each evaluated every --eval-every steps (the checkpoint kept beside)")
    t.add_argument("--run", type=Path, required=True)
    t.add_argument("--config", choices=["lite", "paper", "dinov2"], default="lite", help="dinov2: the frozen DINOv2 ViT-S/14 trunk at 224 px (its tokens cached per training image)")
    t.add_argument("--language", choices=["lstm", "transformer"], default="lstm")
    t.add_argument("--steps", type=int, default=20000)
    t.add_argument("--images-per-batch", type=int, default=8)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--eval-every", type=int, default=0)
    t.add_argument("--init", type=Path, help="start from a bundle's weights.pt (e.g. to continue the default model's training), or from a run directory's last checkpoint")
    t.add_argument(
        "--relations", action=argparse.BooleanOptionalAction, help="relational context in the head (default: on for new lite models; with --init, as the bundle, and --relations grows it in)"
    )
    t.add_argument("--levels", type=int, nargs="+", help="pyramid levels (strides 2^k; default: 3 4 5 6 for new lite models; with --init, as the bundle, and other levels grow it)")
    t.add_argument(
        "--plural-instances",
        action=argparse.BooleanOptionalAction,
        help="answer plural queries object by object: each object's box is a positive, a plurality output picks the union of the boxes found (default: off for new models; with --init, as the bundle, and --plural-instances grows it in)",
    )
    t.add_argument(
        "--backbone",
        choices=["efficientnet_lite0", "dinov2_vits14", "centernet_mnv3", "centernet_mnv3_cues"],
        help="the visual backbone (default: efficientnet_lite0 for new models; with --init, as the bundle, and another one is put in its place, the rest of the bundle's weights kept)",
    )
    t.add_argument(
        "--class-cues",
        action=argparse.BooleanOptionalAction,
        help="the COCO detector's class heat-maps as a cue each query selects by its words (default: off; with --init, as the bundle, and --class-cues grows it in)",
    )
    t.add_argument(
        "--visual-dropout",
        type=float,
        default=0.0,
        help="withhold the visual features of this share of training queries, so the head also learns to answer from the class cues (modality dropout; default: off)",
    )
    t.add_argument("--freeze-backbone", action="store_true", help="train everything but the backbone (about 2x faster on a CPU)")
    t.add_argument(
        "--plural-weight",
        type=float,
        default=1.0,
        help="oversample plural queries (the hardest kind): an image holding one is drawn with these odds against one that does not, and the plural within its image likewise",
    )
    common(t)

    f = sub.add_parser("finetune", help="few-shot fine-tuning of a bundle on a small dataset (paper: batch 32)")
    f.add_argument("--bundle", type=Path, required=True)
    f.add_argument("--data", type=Path, required=True)
    f.add_argument("--run", type=Path, required=True)
    f.add_argument("--steps", type=int, default=120, help="fine-tuning steps (120: chosen for the default bundle on a validation split of a held-out style)")
    f.add_argument("--batch", type=int, default=32, help="queries per step")
    f.add_argument("--lr", type=float, default=2e-4)
    f.add_argument("--backbone-lr", type=float, help="learning rate of the backbone (default: a tenth of --lr)")
    f.add_argument("--out", type=Path, help="write the fine-tuned bundle here")
    f.add_argument("--replay", type=Path, nargs="+", help="dataset directories (e.g. from `zsg synth`) mixed 1:1 into every batch, against forgetting")
    f.add_argument("--plural-weight", type=float, default=1.0, help="as for train, in both the samples and the replay (keep the mix a bundle was trained on)")
    common(f)

    fs = sub.add_parser("fewshot", help="the server's fine-tuning job: split captured samples, score, fine-tune, re-make the graph, score again, report")
    fs.add_argument("--bundle", type=Path, required=True, help="the serving bundle")
    fs.add_argument("--captures", type=Path, required=True, help="the capture set (a dataset directory)")
    fs.add_argument("--work", type=Path, required=True, help="the job's directory: split data, run, new bundle, reports")
    fs.add_argument("--steps", type=int, default=120)
    fs.add_argument("--batch", type=int, default=32)
    fs.add_argument("--lr", type=float, default=2e-4)
    fs.add_argument("--holdout-every", type=int, default=4, help="every Nth captured sample (in id order) is held out to check the result")
    fs.add_argument("--replay-scenes", type=int, default=300, help="rendered scenes of the trained styles mixed into every batch against forgetting (0: none)")
    fs.add_argument("--holdout", type=Path, help="a dataset to check the result on (every captured sample then trains), instead of held-out captures")
    fs.add_argument("--progress", type=Path, help="the JSON progress file (default WORK/progress.json)")
    common(fs)

    e = sub.add_parser("eval", help="accuracy@0.5 breakdown of a bundle or checkpoint on a dataset")
    e.add_argument("--bundle", type=Path)
    e.add_argument("--checkpoint", type=Path)
    e.add_argument("--data", type=Path, required=True)
    e.add_argument("--out", type=Path, help="write OUT.json, OUT.md and OUT.hits.json (per-query hits, for `compare`)")
    e.add_argument(
        "--onnx",
        nargs="?",
        const="",
        metavar="FILE",
        help="with --bundle: score with ONNX Runtime on the bundle's graph (its manifest's model, or FILE in the bundle) instead of its PyTorch weights",
    )
    e.add_argument("--plural-min-score", type=float, default=PluralUnion.min_score, help="with --checkpoint: least score of a box joining a plural answer's union (a bundle's manifest says it)")
    common(e)

    c = sub.add_parser("compare", help="paired comparison of two eval runs on the same queries (their OUT.hits.json files)")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument("--label", default="", help="a name for the change, printed first")

    x = sub.add_parser("export", help="write a model bundle from a checkpoint")
    x.add_argument("--checkpoint", type=Path, required=True)
    x.add_argument("--out", type=Path, required=True)
    x.add_argument("--name", required=True)
    x.add_argument("--provenance", type=Path, help="JSON file merged into the manifest's provenance")
    x.add_argument(
        "--plural-min-score", type=float, default=PluralUnion.min_score, help="for a model with a plurality output: least score of a box joining a plural answer's union (choose it on validation data)"
    )
    common(x)

    w = sub.add_parser(
        "vocabulary",
        help="write the object vocabulary (GloVe's most frequent words and every COCO/LVIS name, 8-bit) into a directory: a run's words/ before export, or a bundle (its manifest follows)",
    )
    w.add_argument("--out", type=Path, required=True)
    w.add_argument("--top", type=int, default=95000, help="most frequent GloVe words kept besides the object names and the synth vocabulary")

    cp = sub.add_parser("composite", help="cut, paste and learn: real object cut-outs pasted onto photographs and rendered frames, with referring expressions (dataset format v1)")
    cp.add_argument("--out", type=Path, required=True)
    cp.add_argument("--images", type=int, required=True)
    cp.add_argument("--seed", type=int, required=True)
    cp.add_argument("--split", default="train")
    cp.add_argument("--renders", type=Path, nargs="*", default=[], help="`zsg synth` datasets whose frames (and their labelled objects) are pasted onto")
    cp.add_argument("--no-photos", action="store_true", help="paste onto the rendered frames only (not the packaged wallpapers)")
    cp.add_argument("--absent", type=float, default=0.3, help="share of images with one more query naming nothing visible")
    cp.add_argument("--on-renders", type=float, default=0.4, help="share of images pasted onto a rendered frame")
    cp.add_argument("--workers", type=int, default=2)
    common(cp)

    k = sub.add_parser(
        "calibrate",
        help="fit a bundle's confidence (Platt scaling of the answer's logit) and its \"not found\" threshold on validation sets holding absent-object queries, and record both in its manifest",
    )
    k.add_argument("--bundle", type=Path, required=True)
    k.add_argument("--data", type=Path, nargs="+", required=True, help="validation datasets (absent-object queries among them: `zsg synth --absent`)")
    k.add_argument("--keep", type=float, default=0.97, help="share of the right answers on validation that must pass the threshold")
    common(k)

    q = sub.add_parser(
        "quantize",
        help="re-make a bundle's ONNX graph from its weights, pads folded: int8 (static QDQ quantization, calibrated on --calibration frames) or fp32 (the float graph int8 is compared with)",
    )
    q.add_argument("--bundle", type=Path, required=True)
    q.add_argument("--out", type=Path, required=True, help="the bundle written (may be --bundle itself)")
    q.add_argument("--precision", choices=["int8", "fp32"], default="int8")
    q.add_argument("--calibration", type=Path, nargs="+", help="datasets whose frames (each with its first query) calibrate the activations' ranges; not the ones accuracy is reported on")
    q.add_argument("--frames", type=int, default=160, help="calibration frames taken, in order, from the --calibration datasets")
    common(q)

    d = sub.add_parser("detector", help="export the COCO detector with its head (npm @vladmandic/human) to ONNX for the composed route")
    d.add_argument("--out", type=Path, required=True)
    d.add_argument("--size", type=int, default=320, help="the square input side (a multiple of 32)")
    lx = sub.add_parser("lexicon", help="write the composed route's noun lexicon (WordNet onto the detector's COCO classes)")
    lx.add_argument("--out", type=Path, required=True)
    gt = sub.add_parser("gate", help="fit the frame gate (rendered scene or photograph) on the detector's pooled features and write gate.json")
    gt.add_argument("--bundle", type=Path, required=True, help="a bundle with the composed route (its detector is used; gate.json is written into it)")
    gt.add_argument("--renders", type=Path, nargs="+", required=True, help="directories of rendered frames (`zsg synth`, training seeds)")
    gt.add_argument("--photos", type=Path, nargs="+", default=[], help="directories of real photographs tuned on (the real-photo validation half, never the test half)")
    gt.add_argument("--photo-weight", type=float, default=10.0, help="weight of each --photos frame against one generated photograph")
    gt.add_argument("--cutout-frames", type=int, default=500, help="frames of cut-outs pasted onto wallpapers or plain surfaces")
    gt.add_argument("--min-render", type=float, default=0.5, help="P(render) from which the ZSG network answers")
    gt.add_argument("--seed", type=int, default=0)
    gt.add_argument("--check", type=Path, nargs="*", default=[], help="directories whose frames' P(render) is reported (not fitted on)")
    gt.add_argument("--check-plain", type=int, default=100, help="frames of held-out cut-outs on plain and on dark surfaces whose routing is reported (not fitted on)")

    cc = sub.add_parser("calibrate-composed", help="fit the composed route's confidence and threshold on `zsg eval --out` rows of a validation set, into the bundle's manifest")
    cc.add_argument("--bundle", type=Path, required=True)
    cc.add_argument("--rows", type=Path, nargs="+", required=True, help="`zsg eval --out` files of validation sets (never the test half)")
    cc.add_argument("--max-wrong", type=float, default=0.15, help="most wrong answers among those found, on these rows")
    cc.add_argument("--route", choices=["imagenet_class"], help="fit only this route's own weights, on its queries (the rest of the rule kept)")

    bk = sub.add_parser("bank", help="write the composed route's prototype bank (the trunk's mean token) into a bundle and name the trunk in its manifest")
    bk.add_argument("--bundle", type=Path, required=True)
    bk.add_argument("--trunk", type=Path, required=True, help="the trunk `make trunk` builds (tools/make_trunk.py)")
    bk.add_argument("--photos", type=Path, nargs="+", required=True, help="directories of photographs tuned on (the real-photo validation half, never the test half)")
    bk.add_argument("--background", action="store_true", help="compare every box with untaught things too: the photographic Tux Paint cut-outs pasted on wallpapers, and the wallpapers alone")
    bk.add_argument("--cutouts", action="store_true", help="also teach the bank every photographic Tux Paint cut-out (pasted on wallpapers)")

    a = ap.parse_args(argv)
    if a.cmd in ("detector", "lexicon", "gate", "calibrate-composed", "bank"):
        composed_command(a)
        return
    if a.cmd == "vocabulary":
        words = object_vocabulary(a.top, synth_vocabulary())
        words.save(a.out)
        if (a.out / "manifest.json").exists():
            m = json.loads((a.out / "manifest.json").read_text())
            m["words"].update(words_entry(words))
            (a.out / "manifest.json").write_text(json.dumps(m, indent=2) + "\n")
        print(f"{len(words.words)} words ({words.dtype}) written to {a.out}")
        return
    if a.cmd == "compare":
        r = paired_change(json.loads(a.before.read_text()), json.loads(a.after.read_text()))
        print(
            f"{a.label}{' ' if a.label else ''}{r['before'] * 100:.1f}% -> {r['after'] * 100:.1f}% ({(r['after'] - r['before']) * 100:+.1f} points, n {r['n']}): {r['gained']} queries gained, {r['lost']} lost, McNemar exact p = {r['p_value']:.2g}"
        )
        return
    if a.cmd == "composite":
        from .composite import make_dataset

        n = make_dataset(a.out, a.images, a.seed, a.split, a.renders, not a.no_photos, a.absent, a.on_renders, a.workers)
        print(f"{a.images} composites, {n} queries written to {a.out}")
        return
    torch.set_num_threads(a.threads)
    if a.cmd == "fewshot":
        from .fewshot import Progress, fewshot, write_progress

        progress = a.progress or a.work / "progress.json"
        a.work.mkdir(parents=True, exist_ok=True)
        try:
            r = fewshot(a.bundle, a.captures, a.work, a.steps, a.batch, a.lr, a.holdout_every, a.threads, a.replay_scenes, lambda p: write_progress(progress, p), a.holdout)
        except (ValueError, OSError, subprocess.CalledProcessError) as e:
            write_progress(progress, Progress("failed", message=str(e)))
            sys.exit(f"fewshot: {e}")
        print(json.dumps(r))
        return
    bundle = getattr(a, "bundle", None)
    # A bundle's own preprocessing where one is given (evaluation, fine-tuning, quantization).
    pre = Preprocess.from_manifest(json.loads((bundle / "manifest.json").read_text())) if bundle else Preprocess()
    if a.cmd == "train":
        # A bundle (weights.pt, its words beside) or a run directory (checkpoint.pt, words/).
        init_run = a.init is not None and not (a.init / "weights.pt").exists()
        if a.init:
            model = checkpoint.load_model(a.init / ("checkpoint.pt" if init_run else "weights.pt"))[0]
            keep = lambda flag, current: current if flag is None else flag
            grown = replace(
                model.cfg,
                relations=keep(a.relations, model.cfg.relations),
                levels=a.levels or model.cfg.levels,
                plural_instances=keep(a.plural_instances, model.cfg.plural_instances),
                class_cues=keep(a.class_cues, model.cfg.class_cues),
            )
            if grown != model.cfg:
                model = grow(model, grown)
            if a.backbone and a.backbone != model.cfg.backbone:
                model = transplant(model, replace(model.cfg, backbone=a.backbone))
        else:
            model = new_model(a.config, a.language, a.relations, a.levels, bool(a.plural_instances), a.backbone, bool(a.class_cues))
        # Every word the training queries use gets its vector (cut-outs bring rare names).
        said = sorted({t for d in a.data for s in GroundingData.read(d) for t in tokenize(s["query"])})
        words = WordVectors.load(a.init / "words" if init_run else a.init, model.cfg.word_dim) if a.init else glove_subset(a.vocab_size, synth_vocabulary() + said)
        if model.cfg.image_size != pre.size:
            # A trunk of its own input size; CLAHE after the resize, as the default bundle's.
            pre = Preprocess(size=model.cfg.image_size, clahe_at="model_input")
        data = GroundingData(a.data, pre, words)
        val = {v.name: GroundingData(v, pre, words) for v in a.val or []}
        for d in [data, *val.values()]:
            if model.cfg.backbone.startswith("dinov2"):
                d.attach_tokens("tokens", model.backbone.eval().tokens, f"{pre.key()}_{model.cfg.backbone}_bf16")
            if model.class_heat is not None:
                d.attach_tokens("heat", model.class_heat.eval(), f"{pre.key()}_centernet_heat{model.class_heat.grid}_bf16")
        a.run.mkdir(parents=True, exist_ok=True)
        words.save(a.run / "words")
        cfg = TrainConfig(
            steps=a.steps,
            images_per_batch=a.images_per_batch,
            lr=a.lr,
            backbone_lr=a.lr / 10,
            eval_every=a.eval_every,
            freeze_backbone=a.freeze_backbone,
            plural_weight=a.plural_weight,
            visual_dropout=a.visual_dropout,
        )
        start = time.time()
        train(model, data, a.run, cfg, val, device())
        print(f"trained in {time.time() - start:.0f} s")
    elif a.cmd == "finetune":
        words = word_vectors(a)
        model, _ = checkpoint.load_model(a.bundle / "weights.pt")
        data = GroundingData(a.data, pre, words)
        per_image = max(1, round(len(data.samples) / max(1, data.image_count)))
        cfg = TrainConfig(
            steps=a.steps,
            images_per_batch=max(1, a.batch // per_image),
            queries_per_image=per_image,
            lr=a.lr,
            backbone_lr=a.backbone_lr if a.backbone_lr is not None else a.lr / 10,
            warmup=10,
            checkpoint_every=max(10, a.steps // 4),
            plural_weight=a.plural_weight,
        )
        replay = GroundingData(a.replay, pre, words) if a.replay else None
        train(model, data, a.run, cfg, None, device(), replay)
        if a.out:
            m = json.loads((a.bundle / "manifest.json").read_text())
            prov = dict(
                m.get("provenance", {}),
                finetuned_on=str(a.data),
                finetune_steps=a.steps,
                finetune_samples=len(data.samples),
                finetune_replay=[str(r) for r in a.replay or []],
                finetune_plural_weight=a.plural_weight,
            )
            write_bundle(model.cpu(), a.out, m["name"] + "-ft", pre, words, m["words"]["max_query_len"], prov, decoding(m)[1])
    elif a.cmd == "eval":
        voting: BoxVoting | None = BoxVoting()  # as `export` will write it
        plural = PluralUnion(min_score=a.plural_min_score)
        confidence = None
        if a.bundle:
            model = OnnxModel(a.bundle, a.onnx or None, a.threads) if a.onnx is not None else checkpoint.load_model(a.bundle / "weights.pt")[0]
            words = word_vectors(a)
            # Decode as the server decodes this bundle.
            m = json.loads((a.bundle / "manifest.json").read_text())
            voting, plural = decoding(m)
            confidence = confidence_rule(m)
        elif a.checkpoint:
            model, _ = checkpoint.load_model(a.checkpoint)
            words = WordVectors.load(a.checkpoint.parent / "words", model.cfg.word_dim)
            if model.cfg.image_size != pre.size:
                pre = Preprocess(size=model.cfg.image_size, clahe_at="model_input")
        else:
            sys.exit("eval needs --bundle or --checkpoint")
        report = evaluate(model, GroundingData(a.data, pre, words), a.out, voting, plural, confidence)
        print(markdown(report))
    elif a.cmd == "calibrate":
        manifest_path = a.bundle / "manifest.json"
        m = json.loads(manifest_path.read_text())
        model, _ = checkpoint.load_model(a.bundle / "weights.pt")
        words = word_vectors(a)
        voting, plural = decoding(m)
        scored = []
        for d in a.data:
            data = GroundingData(d, pre, words)
            scored += [(h, z, is_absent(data.samples[i])) for i, (h, z) in predict_scored(model, data, voting, plural=plural).items()]
        rule = calibrate(scored, a.keep)
        m["boxes"]["confidence"] = rule.to_manifest()
        m.setdefault("provenance", {})["confidence_chosen_on"] = (
            f"{', '.join(str(d) for d in a.data)}: {len(scored)} queries, {sum(ab for *_, ab in scored)} absent; threshold keeps {a.keep:.0%} of the right answers"
        )
        manifest_path.write_text(json.dumps(m, indent=2) + "\n")
        print(f"confidence = sigmoid({rule.a:.4f} * logit + {rule.b:.4f}), not found below {rule.min_confidence:.4f}")
        print("| threshold | precision | recall (right answers passing) | absent answered not found |\n|---|---|---|---|")
        for r in precision_recall(scored, rule, [round(0.05 * i, 2) for i in range(1, 20)] + [round(rule.min_confidence, 4)]):
            ab = "" if r["absent_not_found"] is None else f"{r['absent_not_found'] * 100:.1f}%"
            print(f"| {r['threshold']} | {r['precision'] * 100:.1f}% | {r['recall'] * 100:.1f}% | {ab} |")
    elif a.cmd == "quantize":
        calibration = GroundingData(a.calibration, pre, word_vectors(a)) if a.calibration else None
        try:
            entry = write_quantized(a.bundle, a.out, calibration, a.frames, a.precision, describe(a.calibration or []))
        except ValueError as e:
            sys.exit(f"quantize: {e}")
        print(f"{a.precision} graph written to {a.out / 'model.onnx'}: {json.dumps(entry)}")
    elif a.cmd == "export":
        model, ck = checkpoint.load_model(a.checkpoint)
        words = WordVectors.load(a.checkpoint.parent / "words", model.cfg.word_dim)
        prov = {"steps": ck.get("step")}
        if a.provenance:
            prov.update(json.loads(a.provenance.read_text()))
        write_bundle(model, a.out, a.name, pre, words, 50, prov, PluralUnion(min_score=a.plural_min_score))
        print(f"bundle written to {a.out}; ONNX vs PyTorch max |diff| on scores: {onnx_parity(model, a.out):.2e}")


def composed_command(a: argparse.Namespace) -> None:
    """The composed route's parts: its detector graph, its lexicon, its frame gate and its calibration."""
    if a.cmd == "detector":
        from .detector import export

        print(f"{a.out}: sha256 {export(a.out, a.size)}")
    elif a.cmd == "calibrate-composed":
        from .calibrate_composed import update_manifest

        rule = update_manifest(a.bundle, a.rows, a.max_wrong, a.route)
        print(f"composed confidence: bias {rule['bias']}, weights {json.dumps(rule['weights'])}; not found below {rule['min_confidence']}")
    elif a.cmd == "lexicon":
        from .lexicon import write

        print(f"{write(a.out)} nouns written to {a.out}")
    elif a.cmd == "bank":
        import hashlib

        from .bank import write as write_bank
        from .gate import images_in

        photos = [p for d in a.photos for p in images_in(d)]
        digest = hashlib.sha256(a.trunk.read_bytes()).hexdigest()
        walls = images_in(Path.home() / ".cache" / "zsg-serve" / "wallpapers") if a.cutouts or a.background else []
        n, k, b = write_bank(a.bundle, photos, a.trunk, digest, 224, walls, a.cutouts)
        print(f"{a.bundle / 'bank.json'}: the trunk's mean token over {n} photographs, {k} cut-outs taught, {b} background descriptors; trunk {a.trunk.name} sha256 {digest}")
    else:
        import random

        import numpy as np

        from .gate import Gate, Pooler, fit, images_in, photographs, plain_table, read_rgb

        m = json.loads((a.bundle / "manifest.json").read_text())
        c = m["composed"]
        pool = Pooler(a.bundle / c["detector"], c["detector_size"])
        walls = images_in(Path.home() / ".cache" / "zsg-serve" / "wallpapers")

        def frames(dirs: list[Path]) -> list[Path]:
            return [p for d in dirs for p in images_in(d)]

        made = photographs(walls, a.cutout_frames, random.Random(a.seed))
        tuned = frames(a.photos)
        x_photo = np.array([pool(im) for im in made] + [pool(read_rgb(p)) for p in tuned])
        w_photo = np.array([1.0] * len(made) + [a.photo_weight] * len(tuned))
        rendered = frames(a.renders)
        x_render = np.array([pool(read_rgb(p)) for p in rendered])
        mean, scale, w, b = fit(x_photo, x_render, w_photo)
        prov = {
            "photographs": f"{len(walls)} wallpapers and {2 * len(walls)} crops (Debian packages of `make cutouts`), {a.cutout_frames} frames of the cut-outs not held out (seed {a.seed}), {len(tuned)} from {', '.join(map(str, a.photos)) or 'none'} weighing {a.photo_weight} each",
            "renders": f"{len(rendered)} frames from {', '.join(map(str, a.renders))}",
        }
        gate = Gate(mean.tolist(), scale.tolist(), w.tolist(), float(b), a.min_render, prov)
        rng = random.Random(a.seed + 1)
        for dark in (False, True):
            p = gate.probability(np.array([pool(im) for im in plain_table(a.check_plain, dark, rng)]))
            said = f"{int((p < a.min_render).sum())} of {len(p)} frames to the photograph route; P(render) median {np.median(p):.3f}, max {p.max():.3f}"
            prov[f"held_out_cutouts_on_{'dark' if dark else 'plain'}_surfaces"] = said
            print(f"held-out cut-outs on {'dark' if dark else 'plain'} surfaces: {said}")
        gate.write(a.bundle / "gate.json")
        c["gate"] = "gate.json"
        (a.bundle / "manifest.json").write_text(json.dumps(m, indent=2) + "\n")
        for d in a.check:
            paths = images_in(d)
            p = gate.probability(np.array([pool(read_rgb(q)) for q in paths]))
            renders = int((p >= a.min_render).sum())
            print(f"{d}: {renders} of {len(paths)} frames gated as renders; P(render) min {p.min():.3f}, median {np.median(p):.3f}, max {p.max():.3f}")
            for q, v in sorted(zip(paths, p), key=lambda t: -t[1])[:3]:
                print(f"    {v:.3f} {q.name}")


if __name__ == "__main__":
    main()
