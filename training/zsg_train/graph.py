"""Rewrites of an exported ONNX graph that ONNX Runtime does not do itself.

The exporter writes each TensorFlow "SAME" padding as a `Pad` node whose amounts are computed at
run time from the input's shape (a chain of Shape/Gather/Sub/... nodes). ONNX Runtime cannot fold
that chain (the batch is dynamic), so every padded convolution runs a separate Pad, breaks the
blocked-layout chain around it and, quantized, wraps it in extra Quantize/Dequantize pairs. The
amounts depend only on the image size, which a bundle fixes, so they fold into the convolution's
own (possibly asymmetric) `pads`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx
from onnx import helper


@dataclass(frozen=True)
class Folded:
    """What `fold_pads` changed: for the export's log and the tests."""

    pads_folded: int
    # Nodes no output depended on any more (mostly the shape arithmetic behind the folded pads).
    nodes_pruned: int


def _probe_inputs(model: onnx.ModelProto, batch: int) -> dict[str, np.ndarray]:
    """Zeros for every graph input at `batch` (its other dynamic axes as 4)."""
    out = {}
    for i in model.graph.input:
        t = i.type.tensor_type
        dims = [d.dim_value if d.dim_value else 4 for d in t.shape.dim]
        if dims:
            dims[0] = batch
        dtype = helper.tensor_dtype_to_np_dtype(t.elem_type)
        out[i.name] = np.full(dims, 4 if dtype == np.int64 else 0, dtype=dtype)
    return out


def _pad_amounts(model: onnx.ModelProto, pads: list[onnx.NodeProto]) -> list[np.ndarray] | None:
    """Each Pad node's amounts, or None where they change with the batch (then nothing is folded)."""
    import onnxruntime as ort

    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    for n in pads:
        probe.graph.output.append(helper.make_tensor_value_info(n.input[1], onnx.TensorProto.INT64, None))
    s = ort.InferenceSession(probe.SerializeToString(), providers=["CPUExecutionProvider"])
    names = [n.input[1] for n in pads]
    one, three = s.run(names, _probe_inputs(model, 1)), s.run(names, _probe_inputs(model, 3))
    return one if all(np.array_equal(a, b) for a, b in zip(one, three)) else None


def _attr(node: onnx.NodeProto, name: str, default: object) -> object:
    return next((helper.get_attribute_value(a) for a in node.attribute if a.name == name), default)


def prune(model: onnx.ModelProto) -> int:
    """Drop the nodes no graph output depends on; returns how many."""
    g = model.graph
    needed = {o.name for o in g.output}
    keep = []
    for n in reversed(list(g.node)):
        if any(o in needed for o in n.output):
            keep.append(n)
            needed.update(n.input)
    dropped = len(g.node) - len(keep)
    del g.node[:]
    g.node.extend(reversed(keep))
    for init in [i for i in g.initializer if i.name not in needed]:
        g.initializer.remove(init)
    for dead in [i for i in g.input if i.name not in needed]:
        g.input.remove(dead)
    return dropped


def fold_pads(model: onnx.ModelProto) -> Folded:
    """Fold (in place) every zero, constant-mode Pad of the spatial axes that feeds only a Conv
    into that Conv's `pads`, then prune what no longer feeds an output."""
    g = model.graph
    pads = [n for n in g.node if n.op_type == "Pad"]
    amounts = _pad_amounts(model, pads) if pads else None
    if amounts is None:
        return Folded(0, 0)
    users: dict[str, list[onnx.NodeProto]] = {}
    for n in g.node:
        for i in n.input:
            users.setdefault(i, []).append(n)
    folded = 0
    for pad, p in zip(pads, amounts):
        after = users.get(pad.output[0], [])
        value_given = len(pad.input) > 2 and pad.input[2] != ""
        if _attr(pad, "mode", b"constant") != b"constant" or value_given or len(after) != 1 or after[0].op_type != "Conv":
            continue
        p = [int(x) for x in p]
        rank = len(p) // 2
        if rank != 4 or any(p[:2]) or any(p[rank : rank + 2]) or min(p) < 0:
            continue  # pads the batch or channel axes, or crops: not a convolution's padding
        conv = after[0]
        if any(_attr(conv, "pads", [0, 0, 0, 0])) or _attr(conv, "auto_pad", b"NOTSET") != b"NOTSET":
            continue
        for a in [a for a in conv.attribute if a.name in ("pads", "auto_pad")]:
            conv.attribute.remove(a)
        # ONNX orders Conv pads as (top, left, bottom, right); Pad as (begin of each axis, end of each axis).
        conv.attribute.append(helper.make_attribute("pads", [p[2], p[3], p[rank + 2], p[rank + 3]]))
        conv.input[0] = pad.input[0]
        g.node.remove(pad)
        folded += 1
    return Folded(folded, prune(model))
