"""The shared formats, typed at the boundary: samples checked where they are read (naming file and
line), kept whole through a round trip; a bundle's manifest read into its anchor layout, which
generates exactly the anchors the network was trained with."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import ROOT
from zsg_train.anchors import anchors_from_spec, create_anchors
from zsg_train.data import read_samples
from zsg_train.formats import DATASET_FORMAT_VERSION, FormatError, Manifest, Sample
from zsg_train.model import ModelConfig

GOOD = {"version": 1, "id": "a", "image": "rgb/a.png", "width": 640, "height": 480, "query": "the mug", "boxes": [[1, 2, 30, 40]], "target_kind": "attribute", "future_field": {"x": 1}}


def test_a_sample_round_trips_with_the_fields_this_version_does_not_know() -> None:
    s = Sample.from_json(GOOD)
    assert s.target_kind == "attribute" and s.boxes == [[1, 2, 30, 40]] and s.extra == {"future_field": {"x": 1}}
    assert Sample.from_json(s.to_json()) == s


@pytest.mark.parametrize(
    "change, says",
    [
        ({"version": DATASET_FORMAT_VERSION + 1}, "newer"),
        ({"boxes": [[30, 2, 1, 40]]}, "x1 < x2"),
        ({"boxes": [[1, 2, 3]]}, "boxes are"),
        ({"boxes": []}, "absent"),
        ({"target_kind": "vibe"}, "target_kind"),
        ({"width": 0}, "positive"),
    ],
)
def test_malformed_samples_are_refused_naming_the_problem(change: dict, says: str) -> None:
    with pytest.raises(FormatError, match=says):
        Sample.from_json({**GOOD, **change}, "x.jsonl:3")


def test_reading_a_dataset_names_the_file_and_line_of_a_bad_record(tmp_path) -> None:
    lines = [json.dumps(GOOD), json.dumps({**GOOD, "id": "b", "boxes": [[5, 5, 1, 1]]})]
    (tmp_path / "samples.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"samples\.jsonl:2: each box"):
        read_samples(tmp_path)


def test_every_committed_dataset_sample_follows_the_format() -> None:
    for half in ("val", "test"):
        assert len(read_samples(ROOT / "tests" / "data" / "real_photos" / half)) > 30


def test_the_default_bundles_anchor_layout_generates_the_trained_anchors() -> None:
    bundle = ROOT / "models" / "zsg-lite-synth"
    m = Manifest.from_json(json.loads((bundle / "manifest.json").read_text()))
    cfg = ModelConfig(**m.network)
    from_manifest = anchors_from_spec(m.anchors)
    assert from_manifest.shape[0] == m.anchors.count()
    assert torch.equal(from_manifest, create_anchors(cfg.feature_sizes(), cfg.anchor_scale))
