"""An int8 bundle from a trained one: ONNX Runtime static quantization (QDQ, per-channel int8
weights, uint8 activations), calibrated on preprocessed frames and their queries.

The graph is re-made from the bundle's weights (`weights.pt`), its pads folded (`graph.fold_pads`),
then quantized; everything else in the bundle is kept and the manifest says how the graph was made.
With `precision="fp32"` the same steps stop before quantizing: the float graph the int8 one is
compared with.
"""

from __future__ import annotations

import json
import random
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from . import checkpoint
from .data import GroundingData, batches
from .export import export_onnx, flush_denormals

ROOT = Path(__file__).resolve().parents[2]


def calibration_feeds(data: GroundingData, count: int) -> Iterator[dict[str, np.ndarray]]:
    """Up to `count` single-query model inputs: each image of `data` in order with its first query."""
    n = 0
    for b in batches(data, 8, random.Random(0), augment=False):
        seen: set[int] = set()
        for k in range(len(b.sample_ids)):
            img = int(b.owner[k])
            if img in seen:
                continue
            seen.add(img)
            length = int(b.qlens[k])
            yield {"image": b.images[img : img + 1].numpy(), "qvec": b.qvec[k : k + 1, :length].numpy(), "qlens": np.array([length], np.int64)}
            n += 1
            if n >= count:
                return


def quantize_graph(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]]) -> None:
    """Static QDQ quantization of `src` into `dst`, calibrated (min/max) on `feeds`."""
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter(feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    # ONNX Runtime's own fusions first, so that quantization sees the graph as it will run.
    pre = dst.with_suffix(".pre.onnx")
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    quantize_static(
        str(pre),
        str(dst),
        Reader(),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        calibrate_method=CalibrationMethod.MinMax,
    )


def float_graph(bundle: Path, dst: Path) -> dict:
    """The bundle's float graph, re-made from its weights with pads folded; returns what folding did."""
    model, _ = checkpoint.load_model(bundle / "weights.pt")
    flush_denormals(model)
    return export_onnx(model, dst)


def describe(directories: list[Path]) -> list[dict]:
    """The calibration datasets as the manifest records them: a rendered one by how to render it
    again, another by its name."""
    out = []
    for d in directories:
        meta = d / "dataset.json"
        if meta.exists():
            m = json.loads(meta.read_text())
            out.append({k: m[k] for k in ("generator", "seed", "scenes", "split", "disambiguation") if k in m})
        elif d.resolve().is_relative_to(ROOT):
            out.append({"dataset": str(d.resolve().relative_to(ROOT))})
        else:
            out.append({"dataset": d.name})
    return out


def write_quantized(bundle: Path, out: Path, calibration: GroundingData | None, count: int, precision: str = "int8", sources: list[dict] | None = None) -> dict:
    """`out`: `bundle` with its graph re-made at `precision` (int8 needs `calibration`); returns
    the manifest's new `graph` entry. `out` may be `bundle` itself."""
    manifest = json.loads((bundle / "manifest.json").read_text())
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = Path(tmp) / "fp32.onnx"
        folded = float_graph(bundle, fp32)
        entry: dict = {"precision": precision, **folded}
        if precision == "int8":
            if calibration is None:
                raise ValueError("an int8 graph needs calibration data (--calibration DIR ...)")
            feeds = list(calibration_feeds(calibration, count))
            quantize_graph(fp32, Path(tmp) / "int8.onnx", feeds)
            shutil.move(Path(tmp) / "int8.onnx", out / manifest["model"])
            entry["quantization"] = {
                "tool": "onnxruntime.quantization.quantize_static",
                "format": "QDQ",
                "weights": "int8, per channel",
                "activations": "uint8, min/max calibrated",
                "calibration_frames": len(feeds),
                **({"calibration_data": sources} if sources else {}),
            }
        else:
            shutil.move(fp32, out / manifest["model"])
    if out.resolve() != bundle.resolve():
        for f in bundle.iterdir():
            if f.is_file() and f.name not in ("manifest.json", manifest["model"]):
                shutil.copy2(f, out / f.name)
    manifest["graph"] = entry
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return entry
