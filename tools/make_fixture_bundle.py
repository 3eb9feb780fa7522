"""Writes a small ZSG-shaped model bundle whose outputs are predictable, for tests.

The graph (built with the `onnx` helper, no PyTorch) has the real bundle's inputs and outputs
on a 4x4 feature map (144 anchors):

    score logit of anchor a = 10 * mean(image channel 0 over a's cell)
                              - 0.1 * (scale_index(a) - (qlens - 1) mod 3)^2
                              - 0.05 * [ratio_index(a) != 1]
    regression = 0

so a bright square in one cell wins that cell, the query's word count picks the anchor scale
(1 word: smallest, 2: middle, 3: largest), square anchors win ties, and boxes are the anchors.

Usage: python tools/make_fixture_bundle.py OUT_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

GRID, PER_CELL, SIZE = 4, 9, 300
ROOT = Path(__file__).resolve().parents[1]


def graph() -> onnx.ModelProto:
    a = GRID * GRID * PER_CELL
    k = SIZE // GRID
    w = np.zeros((1, 3, k, k), np.float32)
    w[0, 0] = 1.0 / (k * k)
    s_idx = np.tile(np.arange(3, dtype=np.float32), GRID * GRID * 3)  # anchor = cell*9 + ratio*3 + scale
    r_idx = np.tile(np.repeat(np.arange(3, dtype=np.float32), 3), GRID * GRID)
    inits = [
        numpy_helper.from_array(w, "pool_w"),
        numpy_helper.from_array(s_idx.reshape(1, a), "s_idx"),
        numpy_helper.from_array(np.where(r_idx == 1, 0.0, -0.05).astype(np.float32).reshape(1, a), "r_bias"),
        numpy_helper.from_array(np.array([0, -1, 1], np.int64), "shape_b_cells_1"),
        numpy_helper.from_array(np.array([1, 1, PER_CELL], np.int64), "tile9"),
        numpy_helper.from_array(np.array([0, a, 1], np.int64), "shape_b_a_1"),
        numpy_helper.from_array(np.array([1, 1, 4], np.int64), "tile4"),
        numpy_helper.from_array(np.array(1, np.int64), "one_i"),
        numpy_helper.from_array(np.array(3, np.int64), "three_i"),
        numpy_helper.from_array(np.array([-1, 1], np.int64), "shape_b1"),
        numpy_helper.from_array(np.array(10.0, np.float32), "ten"),
        numpy_helper.from_array(np.array(-0.1, np.float32), "m01"),
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(np.array([2], np.int64), "axis2"),
    ]
    nodes = [
        helper.make_node("Conv", ["image", "pool_w"], ["pooled"], strides=[k, k]),  # [B,1,4,4]
        helper.make_node("Reshape", ["pooled", "shape_b_cells_1"], ["cells"]),  # [B,16,1]
        helper.make_node("Tile", ["cells", "tile9"], ["cells9"]),  # [B,16,9]
        helper.make_node("Reshape", ["cells9", "shape_b_a_1"], ["bright"]),  # [B,A,1]
        helper.make_node("Mul", ["bright", "ten"], ["bright10"]),
        helper.make_node("Sub", ["qlens", "one_i"], ["ql1"]),
        helper.make_node("Mod", ["ql1", "three_i"], ["target_i"], fmod=0),
        helper.make_node("Cast", ["target_i"], ["target_f"], to=TensorProto.FLOAT),
        helper.make_node("Reshape", ["target_f", "shape_b1"], ["target"]),  # [B,1]
        helper.make_node("Sub", ["s_idx", "target"], ["ds"]),  # [B,A]
        helper.make_node("Mul", ["ds", "ds"], ["ds2"]),
        helper.make_node("Mul", ["ds2", "m01"], ["bonus0"]),
        helper.make_node("Add", ["bonus0", "r_bias"], ["bonus1"]),
        helper.make_node("Unsqueeze", ["bonus1", "axis2"], ["bonus"]),  # [B,A,1]
        helper.make_node("Add", ["bright10", "bonus"], ["att_out"]),
        helper.make_node("Mul", ["att_out", "zero"], ["z"]),
        helper.make_node("Tile", ["z", "tile4"], ["bbx_out"]),
        # qvec is part of the contract; the fixture reads its shape so the input stays live.
        helper.make_node("Shape", ["qvec"], ["qshape"]),
    ]
    g = helper.make_graph(
        nodes,
        "zsg_fixture",
        [
            helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, SIZE, SIZE]),
            helper.make_tensor_value_info("qvec", TensorProto.FLOAT, ["batch", "words", 50]),
            helper.make_tensor_value_info("qlens", TensorProto.INT64, ["batch"]),
        ],
        [
            helper.make_tensor_value_info("att_out", TensorProto.FLOAT, ["batch", a, 1]),
            helper.make_tensor_value_info("bbx_out", TensorProto.FLOAT, ["batch", a, 4]),
        ],
        inits,
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], producer_name="zsg fixture")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def main(out: Path) -> None:
    sys.path.insert(0, str(ROOT / "training"))
    from zsg_train.words import glove_subset

    out.mkdir(parents=True, exist_ok=True)
    onnx.save(graph(), out / "model.onnx")
    extra = "the red mug bowl can grab left of next to leftmost please cereal box soda flashlight".split()
    words = glove_subset(2000, extra)
    words.save(out)
    manifest = {
        "format": "zsg-bundle",
        "format_version": 1,
        "name": "zsg-fixture",
        "model": "model.onnx",
        "inputs": {"image": "image", "qvec": "qvec", "qlens": "qlens"},
        "outputs": {"scores": "att_out", "regression": "bbx_out"},
        "image": {"width": SIZE, "height": SIZE, "channel_order": "rgb", "scale": 255.0, "mean": [0, 0, 0], "std": [1, 1, 1], "resize": "bilinear"},
        "clahe": {"enabled": True, "clip_limit": 2.0, "tile_grid": [8, 8], "colour_space": "yuv"},
        "words": {
            "vocab": "vocab.txt",
            "vectors": "vectors.f16",
            "dtype": "f16",
            "dim": 50,
            "count": len(words.words),
            "max_query_len": 50,
            "tokenizer": "lowercase_alnum_runs",
            "source": "GloVe 6B 50d",
        },
        "anchors": {"ratios": [0.5, 1.0, 2.0], "scales": [1.0, 2 ** (1 / 3), 2 ** (2 / 3)], "anchor_scale": 1.0, "feature_maps": [[GRID, GRID]], "per_cell": PER_CELL},
        "boxes": {"convention": "yxyx_minus1_1", "regression": "zsgnet_cthw_exp"},
        "provenance": {"note": "test fixture with predictable outputs (tools/make_fixture_bundle.py); not a trained model"},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
