"""The real-photo evaluation set: well-formed, its halves disjoint, every image accounted for in
its sources (package, path, licence) and of the size its samples claim; absent-object queries
(naming nothing in the photograph) carry no box."""

from __future__ import annotations

import json

import cv2
from conftest import ROOT
from zsg_train.data import read_samples

SET = ROOT / "tests" / "data" / "real_photos"
KINDS = {"category", "attribute", "spatial", "plural"}


def test_the_real_photo_set_has_two_disjoint_halves_of_well_formed_queries() -> None:
    sources = json.loads((SET / "sources.json").read_text())
    listed = {im["id"] for im in sources["images"]}
    images: dict[str, set[str]] = {}
    queries = absent = 0
    for half in ("val", "test"):
        samples = read_samples(SET / half)
        ids = [s["id"] for s in samples]
        assert len(ids) == len(set(ids)), f"{half}: duplicate sample ids"
        for s in samples:
            img = cv2.imread(str(SET / half / s["image"]))
            assert img is not None, f"{half}/{s['image']} is missing"
            assert img.shape[:2] == (s["height"], s["width"]), s["id"]
            assert s["target_kind"] in KINDS and isinstance(s["zero_shot"], bool), s["id"]
            if s.get("absent"):
                assert not s["boxes"], f"{s['id']}: an absent-object query has no box"
            else:
                assert (len(s["boxes"]) > 1) == (s["target_kind"] == "plural") and s["boxes"], s["id"]
            for x1, y1, x2, y2 in s["boxes"]:
                assert 0 <= x1 < x2 <= s["width"] and 0 <= y1 < y2 <= s["height"], s["id"]
        images[half] = {s["scene"] for s in samples}
        queries += len(samples)
        absent += sum(bool(s.get("absent")) for s in samples)
    assert not images["val"] & images["test"], "an image is in both halves"
    assert images["val"] | images["test"] == listed, "sources.json and the labelled images disagree"
    assert queries - absent >= 50 and absent >= 20 and len(listed) >= 20
    for im in sources["images"]:
        assert im["package"] in sources["packages"] and im["licence"] and im["path"], im["id"]
