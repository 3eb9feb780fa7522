"""The graph rewrites and the int8 bundle: pads fold into convolutions without changing a score,
what must not fold is left alone, and a quantized bundle is made, recorded and scored."""

from __future__ import annotations

import json
import random

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper
from zsg_train.data import GroundingData, Preprocess, batches
from zsg_train.evaluate import evaluate
from zsg_train.export import export_onnx, write_bundle
from zsg_train.graph import fold_pads
from zsg_train.model import ModelConfig, ZSGNet
from zsg_train.onnx_model import OnnxModel
from zsg_train.quantize import write_quantized
from zsg_train.train import new_model


def run(model: onnx.ModelProto, feed: dict) -> list[np.ndarray]:
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, feed)


def test_exported_graphs_have_their_same_pads_folded_and_score_as_before(tmp_path) -> None:
    model = ZSGNet(ModelConfig(image_size=96), pretrained=False).eval()
    path = tmp_path / "m.onnx"
    folded = export_onnx(model, path)
    graph = onnx.load(str(path))
    assert folded["pads_folded"] > 0 and not [n for n in graph.graph.node if n.op_type == "Pad"]
    # TF "SAME" at stride 2 pads the odd pixel on the bottom and right only: asymmetric pads.
    pads = [list(a.ints) for n in graph.graph.node if n.op_type == "Conv" for a in n.attribute if a.name == "pads"]
    assert any(p[0] != p[2] or p[1] != p[3] for p in pads)
    rng = np.random.default_rng(0)
    for batch in (1, 3):
        feed = {"image": rng.standard_normal((batch, 3, 96, 96), dtype=np.float32), "qvec": rng.standard_normal((batch, 4, 50), dtype=np.float32), "qlens": np.full((batch,), 4, np.int64)}
        with torch.no_grad():
            want = model(torch.from_numpy(feed["image"]), torch.from_numpy(feed["qvec"]), torch.from_numpy(feed["qlens"]))
        got = run(graph, feed)
        assert max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want)) < 1e-4


def pad_then(mode: str, consumers: int) -> onnx.ModelProto:
    """x -> Pad(mode) -> `consumers` 3x3 convolutions, summed."""
    w = helper.make_tensor("w", TensorProto.FLOAT, [1, 1, 3, 3], [1.0] * 9)
    pads = helper.make_tensor("pads", TensorProto.INT64, [8], [0, 0, 0, 0, 0, 0, 1, 1])
    nodes = [helper.make_node("Pad", ["x", "pads"], ["p"], mode=mode)]
    outs = []
    for k in range(consumers):
        nodes.append(helper.make_node("Conv", ["p", "w"], [f"c{k}"], kernel_shape=[3, 3], strides=[2, 2]))
        outs.append(f"c{k}")
    nodes.append(helper.make_node("Sum", outs, ["y"]))
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 1, 6, 6])], [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], [w, pads])
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])


@pytest.mark.parametrize(("mode", "consumers", "folds"), [("constant", 1, True), ("reflect", 1, False), ("constant", 2, False)])
def test_only_a_zero_pad_feeding_one_convolution_is_folded(mode: str, consumers: int, folds: bool) -> None:
    model = pad_then(mode, consumers)
    x = {"x": np.arange(72, dtype=np.float32).reshape(2, 1, 6, 6)}
    want = run(model, x)[0]
    assert fold_pads(model).pads_folded == int(folds)
    assert any(n.op_type == "Pad" for n in model.graph.node) != folds
    np.testing.assert_allclose(run(model, x)[0], want)


def test_an_int8_bundle_is_written_recorded_and_scores_like_its_float_graph(tiny_data, words, tmp_path) -> None:
    pre = Preprocess()
    data = GroundingData(tiny_data, pre, words, workers=1)
    base = tmp_path / "base"
    model = new_model("lite")
    with torch.no_grad():
        # An untrained head scores every anchor alike; spread its scores as training would.
        torch.manual_seed(0)
        for p in model.head.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    write_bundle(model, base, "base", pre, words, 50, {})
    with pytest.raises(ValueError, match="calibration"):
        write_quantized(base, tmp_path / "nothing", None, 8)
    fp32, int8 = tmp_path / "fp32", tmp_path / "int8"
    assert write_quantized(base, fp32, None, 8, precision="fp32")["precision"] == "fp32"
    entry = write_quantized(base, int8, data, 8)
    m = json.loads((int8 / "manifest.json").read_text())
    assert m["graph"] == entry and entry["quantization"]["calibration_frames"] == 8
    ops = {n.op_type for n in onnx.load(str(int8 / "model.onnx")).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    assert (int8 / "weights.pt").read_bytes() == (base / "weights.pt").read_bytes()
    assert (int8 / "model.onnx").stat().st_size < (fp32 / "model.onnx").stat().st_size / 2
    # Scored by ONNX Runtime on the same queries, the int8 graph's anchor scores follow the float one's.
    a, b = OnnxModel(fp32), OnnxModel(int8)
    batch = next(batches(data, 4, random.Random(0), augment=False))
    sa, sb = a.scores(batch)[0].flatten().numpy(), b.scores(batch)[0].flatten().numpy()
    assert np.corrcoef(sa, sb)[0, 1] > 0.9
    assert evaluate(b, data)["overall"]["n"] == len(data.samples)
