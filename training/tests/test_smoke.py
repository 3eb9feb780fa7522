"""End to end on a tiny generated set: ~20 training steps, export, ONNX parity, the server's
tokenizer on the exported bundle, evaluation report, and a short fine-tune."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import torch
from conftest import ZSG
from zsg_train import checkpoint
from zsg_train.anchors import BoxVoting
from zsg_train.data import GroundingData, Preprocess
from zsg_train.evaluate import evaluate
from zsg_train.export import onnx_parity, write_bundle
from zsg_train.train import TrainConfig, new_model, train


def test_train_export_parity_eval(tiny_data, words, tmp_path) -> None:
    pre = Preprocess()
    data = GroundingData(tiny_data, pre, words, workers=1)
    model = new_model("lite")
    run = tmp_path / "run"
    train(model, data, run, TrainConfig(steps=20, images_per_batch=4, warmup=5, checkpoint_every=10))
    log = [line.split("\t") for line in (run / "log.tsv").read_text().splitlines()]
    assert len(log) == 20 and all(np.isfinite(float(r[1])) for r in log)
    # Resuming at the end is a no-op that keeps the step.
    resumed, ck = checkpoint.load_model(run / "checkpoint.pt")
    assert ck["step"] == 20
    bundle = tmp_path / "bundle"
    with torch.no_grad():
        # The smallest denormal float32, written as bits (the process may be in flush-to-zero mode).
        resumed.head[0].weight.view(-1)[:1].view(torch.int32).fill_(1)
    write_bundle(resumed, bundle, "smoke", pre, words, 50, {"steps": 20})
    assert onnx_parity(resumed, bundle, batch=3, words=5) <= 1e-4
    assert denormal_initializers(bundle / "model.onnx") == 0, "write_bundle leaves no denormal weight behind"
    m = json.loads((bundle / "manifest.json").read_text())
    assert m["anchors"]["feature_maps"] == [[38, 38], [19, 19], [10, 10], [5, 5]] and m["words"]["count"] == len(words.words)
    # The server decodes with the box voting `eval` measured (src/model/manifest.rs reads it).
    assert m["boxes"]["voting"] == {"min_iou": BoxVoting().min_iou, "top": BoxVoting().top}
    # The server reads the bundle's words exactly as Python does.
    out = subprocess.run([str(ZSG), "tokenize", "--model", str(bundle), "grab the red coffee mug"], check=True, capture_output=True, text=True).stdout
    idx = words.index()
    assert json.loads(out)["indices"] == [idx[w] for w in ["grab", "the", "red", "coffee", "mug"]]
    report = evaluate(resumed, data, tmp_path / "eval")
    assert report["overall"]["n"] == len(data.samples)
    assert "kind/category" in report and (tmp_path / "eval.md").read_text().startswith("| subset")
    hits = json.loads((tmp_path / "eval.hits.json").read_text())
    assert sorted(hits) == sorted(s["id"] for s in data.samples)
    assert sum(hits.values()) == round(report["overall"]["accuracy"] * len(hits))


def test_finetune_cli_writes_a_loadable_bundle(tiny_data, words, tmp_path) -> None:
    pre = Preprocess()
    model = new_model("lite")
    base = tmp_path / "base"
    write_bundle(model, base, "base", pre, words, 50, {})
    out = tmp_path / "ft"
    import sys

    subprocess.run(
        [
            sys.executable,
            "-m",
            "zsg_train",
            "finetune",
            "--bundle",
            str(base),
            "--data",
            str(tiny_data),
            "--run",
            str(tmp_path / "ftrun"),
            "--steps",
            "3",
            "--batch",
            "8",
            "--replay",
            str(tiny_data),
            "--plural-weight",
            "2",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
        cwd=ZSG.parents[2] / "training",
    )
    m = json.loads((out / "manifest.json").read_text())
    assert m["name"] == "base-ft" and m["provenance"]["finetune_steps"] == 3 and m["provenance"]["finetune_replay"] == [str(tiny_data)] and m["provenance"]["finetune_plural_weight"] == 2
    tuned, _ = checkpoint.load_model(out / "weights.pt")
    before = dict(model.state_dict())
    changed = [k for k, v in tuned.state_dict().items() if v.is_floating_point() and not torch_close(v, before[k])]
    assert changed, "fine-tuning changed no weight"


def denormal_initializers(path) -> int:
    import onnx
    from onnx import numpy_helper

    # By their bits: after `train()` this process flushes denormals, and comparisons see them as 0.
    bits = [numpy_helper.to_array(t).view(np.int32) for t in onnx.load(str(path)).graph.initializer if t.data_type == onnx.TensorProto.FLOAT]
    return sum(int((((b & 0x7F800000) == 0) & ((b & 0x007FFFFF) != 0)).sum()) for b in bits)


def torch_close(a, b) -> bool:
    return bool(torch.allclose(a.float(), b.float(), atol=1e-3))


def test_train_cli_grows_relations_and_a_level_into_a_bundle_and_keeps_a_frozen_backbone(tiny_data, words, tmp_path) -> None:
    import sys

    pre = Preprocess()
    old = new_model("lite", relations=False, levels=[3, 4, 5])
    base = tmp_path / "base"
    write_bundle(old, base, "base", pre, words, 50, {})
    second = tmp_path / "second"
    subprocess.run([str(ZSG), "synth", "--out", str(second), "--scenes", "4", "--seed", "78", "--size", "320x240"], check=True, capture_output=True)
    assert len(GroundingData([tiny_data, second], pre, words, workers=1).samples) == len(GroundingData(tiny_data, pre, words, workers=1).samples) + len(
        GroundingData(second, pre, words, workers=1).samples
    )
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "zsg_train",
        "train",
        "--init",
        str(base),
        "--relations",
        "--levels",
        "3",
        "4",
        "5",
        "6",
        "--freeze-backbone",
        "--data",
        str(tiny_data),
        str(second),
        "--run",
        str(run),
        "--steps",
        "3",
        "--images-per-batch",
        "4",
    ]
    subprocess.run(cmd, check=True, capture_output=True, cwd=ZSG.parents[2] / "training")
    trained, ck = checkpoint.load_model(run / "checkpoint.pt")
    assert ck["step"] == 3 and trained.cfg.relations and not old.cfg.relations and trained.cfg.levels == [3, 4, 5, 6]
    start = {k: v.float() for k, v in checkpoint.load_model(base / "weights.pt")[0].state_dict().items()}
    after = trained.state_dict()
    assert all(v.equal(start[k]) for k, v in after.items() if k.startswith("backbone.") and v.is_floating_point())
    assert not all(v.equal(start[k]) for k, v in after.items() if k.startswith("head.") and v.shape == start[k].shape)


def test_plural_instances_grow_export_and_load_in_the_server(tiny_data, words, tmp_path) -> None:
    """A bundle grown a plurality output: trained a few steps through the CLI, exported with its
    plural rule, ONNX parity on the plurality logits too, and `zsg ground` loads and answers."""
    import os
    import sys

    pre = Preprocess()
    base = tmp_path / "base"
    write_bundle(new_model("lite"), base, "base", pre, words, 50, {})
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    cwd = ZSG.parents[2] / "training"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "zsg_train",
            "train",
            "--init",
            str(base),
            "--plural-instances",
            "--freeze-backbone",
            "--data",
            str(tiny_data),
            "--run",
            str(run),
            "--steps",
            "3",
            "--images-per-batch",
            "4",
        ],
        check=True,
        capture_output=True,
        cwd=cwd,
    )
    trained, _ = checkpoint.load_model(run / "checkpoint.pt")
    assert trained.cfg.plural_instances and trained.plurality is not None
    # Three steps teach it nothing: make it call every query plural, so the server must unite boxes.
    with torch.no_grad():
        trained.plurality.weight.zero_()
        trained.plurality.bias.fill_(10.0)
    checkpoint.save(run / "plural.pt", trained)
    subprocess.run(
        [sys.executable, "-m", "zsg_train", "export", "--checkpoint", str(run / "plural.pt"), "--out", str(bundle), "--name", "plural", "--plural-min-score", "0"],
        check=True,
        capture_output=True,
        cwd=cwd,
    )
    m = json.loads((bundle / "manifest.json").read_text())
    assert m["outputs"]["plural"] == "plural_out" and m["boxes"]["plural"] == {"min_score": 0.0, "nms_iou": 0.4, "max_boxes": 10}
    assert onnx_parity(trained, bundle, batch=3, words=5) <= 1e-4
    # Bundles without the output say nothing of it (the server then never unions boxes).
    assert "plural" not in json.loads((base / "manifest.json").read_text())["boxes"]
    if not os.environ.get("ZSG_ORT_LIB"):
        return  # `make test` sets it; the server half needs ONNX Runtime
    image = tiny_data / json.loads((tiny_data / "samples.jsonl").read_text().splitlines()[0])["image"]
    out = subprocess.run([str(ZSG), "ground", "--model", str(bundle), "--image", str(image), "--query", "the bowls"], check=True, capture_output=True, text=True).stdout
    (answer,) = json.loads(out)["boxes"]
    # A plural answer: its box is the union of its objects' boxes, the strongest object's score its own.
    objects = answer["objects"]
    # (Every distinct box joins at min_score 0: as many as the rule allows.)
    assert len(objects) == 10 and objects[0]["score"] == answer["score"]
    for edge, pick in (("x1", min), ("y1", min), ("x2", max), ("y2", max)):
        assert abs(answer[edge] - pick(o[edge] for o in objects)) < 1e-3
