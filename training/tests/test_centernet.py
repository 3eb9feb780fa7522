"""The COCO detector read from its npm package: TF's resize semantics kept, the feature maps sized
as the anchors expect, and the converted graph still a detector on real photographs (decoded as
the package's own graph decodes it, its best boxes cover the labelled objects)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import ROOT
from zsg_train.centernet import BOX_SIZES, HEATMAP, CenterNetBackbone, TfjsGraph, _resize_asymmetric, package_dir
from zsg_train.data import is_absent, read_samples

MODEL = package_dir() / "models" / "centernet.json"
needs_package = pytest.mark.skipif(not MODEL.exists(), reason=f"{MODEL} missing: run `make venv-train`")


def test_resize_follows_tensorflow_without_half_pixel_centres() -> None:
    x = torch.tensor([0.0, 10.0, 20.0]).view(1, 1, 1, 3)
    # TF: source = destination * 3 / 6, the last pixels clamped to the edge.
    assert _resize_asymmetric(x, (1, 6)).flatten().tolist() == [0.0, 5.0, 10.0, 15.0, 20.0, 20.0]


@needs_package
def test_the_backbone_keeps_the_sizes_the_anchors_expect() -> None:
    bb = CenterNetBackbone().eval()
    with torch.no_grad():
        out = bb(torch.zeros(1, 3, 300, 300))
    assert {k: tuple(v.shape[2:]) for k, v in out.items()} == {3: (38, 38), 4: (19, 19), 5: (10, 10)}
    assert {k: v.shape[1] for k, v in out.items()} == bb.out_channels


@needs_package
def test_the_converted_detector_still_finds_the_objects_in_real_photos() -> None:
    """For each labelled object of the real validation photos: is one of the detector's 20 best
    boxes (any COCO class) on it at IoU >= 0.5? A wrong weight layout, padding or resize finds
    almost none."""
    heads = [HEATMAP, BOX_SIZES]
    graph = TfjsGraph(MODEL, heads).eval()
    half = ROOT / "tests" / "data" / "real_photos" / "val"
    found = total = 0
    boxes_of: dict[str, np.ndarray] = {}
    for s in read_samples(half):
        if is_absent(s):
            continue
        if s["image"] not in boxes_of:
            rgb = cv2.cvtColor(cv2.imread(str(half / s["image"])), cv2.COLOR_BGR2RGB)
            x = torch.from_numpy(cv2.resize(rgb, (512, 512)).astype(np.float32)).permute(2, 0, 1)[None]
            with torch.no_grad():
                out = graph(x)
            heat, wh = out[heads[0]][0], out[heads[1]][0] * 16  # distances in input pixels
            peaks = heat * (heat == F.max_pool2d(heat[None], 3, 1, 1)[0])
            idx = peaks.flatten().topk(20).indices % (128 * 128)
            ys, xs = (idx // 128).float() * 4, (idx % 128).float() * 4
            d = wh[:, idx // 128, idx % 128]
            b = torch.stack([xs - d[0], ys - d[1], xs + d[2], ys + d[3]], 1).numpy()
            boxes_of[s["image"]] = b * np.array([s["width"], s["height"]] * 2) / 512
        gt = np.array(s["boxes"], dtype=np.float64)
        target = np.array([gt[:, 0].min(), gt[:, 1].min(), gt[:, 2].max(), gt[:, 3].max()])
        b = boxes_of[s["image"]]
        ix = np.clip(np.minimum(b[:, 2], target[2]) - np.maximum(b[:, 0], target[0]), 0, None)
        iy = np.clip(np.minimum(b[:, 3], target[3]) - np.maximum(b[:, 1], target[1]), 0, None)
        inter = ix * iy
        union = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) + (target[2] - target[0]) * (target[3] - target[1]) - inter
        found += bool((inter / union >= 0.5).any())
        total += 1
    # Measured when the converter was written: 18 of 24.
    assert total >= 20 and found / total >= 0.6, f"{found} of {total}"
