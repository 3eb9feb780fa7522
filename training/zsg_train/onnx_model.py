"""A bundle's ONNX model, run by ONNX Runtime as the server runs it, behind the interface
evaluation needs: so a bundle's fp32 and int8 graphs are scored on the same queries, with the
same preprocessing and decoding as its PyTorch weights."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from .data import Batch
from .model import ModelConfig


def session_options(threads: int):
    """The server's session settings: `threads` intra-op threads, no spinning, denormals as zero."""
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.add_session_config_entry("session.intra_op.allow_spinning", "0")
    o.add_session_config_entry("session.set_denormal_as_zero", "1")
    return o


class OnnxModel:
    """Scores batches with `bundle`'s ONNX graph (the manifest's `model`, or `model_file`)."""

    def __init__(self, bundle: Path, model_file: str | None = None, threads: int = 2):
        import onnxruntime as ort

        m = json.loads((bundle / "manifest.json").read_text())
        # The anchors and sizes evaluation decodes with: the network's own configuration.
        self.cfg = ModelConfig(**m["network"])
        self.has_plural = "plural" in m["outputs"]
        self.path = bundle / (model_file or m["model"])
        self.session = ort.InferenceSession(str(self.path), session_options(threads), providers=["CPUExecutionProvider"])

    def scores(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(scores [Q, A, 1], regression [Q, A, 4], whether each query reads as plural [Q])."""
        feed = {"image": b.images[b.owner].numpy(), "qvec": b.qvec.numpy(), "qlens": b.qlens.numpy().astype(np.int64)}
        out = self.session.run(None, feed)
        plural = torch.from_numpy(out[2]) >= 0 if self.has_plural else torch.zeros(len(b.sample_ids), dtype=torch.bool)
        return torch.from_numpy(out[0]), torch.from_numpy(out[1]), plural
