"""Cut, paste and learn: stamp names, colours and the photo test; WordNet senses; what a phrase
picks out among pasted objects; pasting; and composites made from the real package whose labels
agree with their own label maps."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
from zsg_train.composite import Ref, Settings, Thing, candidates, paste, phrase, plural, resolve
from zsg_train.stamps import colour_name, default_dir, describe, flat_share
from zsg_train.wordnet import FOOD, WordNet
from zsg_train.wordnet import default_dir as wordnet_dir

needs_packages = pytest.mark.skipif(not (default_dir().is_dir() and (wordnet_dir() / "index.noun").exists()), reason="Tux Paint stamps or WordNet missing: run `make cutouts`")


def test_a_stamps_description_gives_its_head_noun() -> None:
    assert describe("A pair of closed scissors.") == "scissors"
    assert describe("A ripe, red tomato!") == "tomato"
    assert describe("A glass of water.") == "glass"
    assert describe("A “Granny Smith” apple.") == "apple"
    assert describe("An electric kettle.") == "kettle"


def test_a_colour_is_named_only_where_the_pixels_agree() -> None:
    red = np.zeros((20, 20, 4), np.uint8)
    red[..., 0], red[..., 3] = 200, 255
    assert colour_name(red) == "red"
    mixed = red.copy()
    mixed[:, 10:, :3] = (20, 40, 200)
    assert colour_name(mixed) is None
    # Transparent pixels are not the object: a red object on a blue transparent surround is red.
    framed = mixed.copy()
    framed[:, 10:, 3] = 0
    assert colour_name(framed) == "red"


def test_drawings_repeat_their_neighbours_colour_and_photographs_do_not() -> None:
    flat = np.full((30, 30, 4), 255, np.uint8)
    noisy = np.random.default_rng(0).integers(0, 255, (30, 30, 4)).astype(np.uint8)
    noisy[..., 3] = 255
    assert flat_share(flat) == 1.0
    assert flat_share(noisy) < 0.05


def test_plurals_of_compound_and_irregular_names() -> None:
    assert [plural(n) for n in ("soda can", "box", "cherry", "mouse", "glass", "toy")] == ["soda cans", "boxes", "cherries", "mice", "glasses", "toys"]


def thing(i: int, name: str, colour: str | None, x: float, also: tuple[str, ...] = ()) -> Thing:
    return Thing(i, name, colour, {name, *also}, pixels=4000, pasted=4000, bbox=[int(x) - 20, 100, int(x) + 20, 160], center=(x, 130.0))


def test_a_phrase_picks_out_exactly_its_targets_or_nothing() -> None:
    w, h = 640, 480
    things = [thing(1, "apple", "red", 100, ("fruit",)), thing(2, "apple", "green", 400, ("fruit",)), thing(3, "bowl", "blue", 250, ("container",))]
    assert resolve(Ref("apple"), things, w, h) is None  # two apples
    assert resolve(Ref("apple", colour="green"), things, w, h) == [2]
    assert resolve(Ref("apple", relation="leftmost"), things, w, h) == [1]
    assert resolve(Ref("apple", plural=True), things, w, h) == [1, 2]
    assert resolve(Ref("fruit"), things, w, h) is None  # a superordinate name covers both apples
    assert resolve(Ref("container"), things, w, h) == [3]
    assert resolve(Ref("apple", relation="right_of", landmark="bowl"), things, w, h) == [2]
    assert resolve(Ref("banana"), things, w, h) is None
    # Too close to tell which is leftmost: refused.
    close = [thing(1, "apple", None, 100), thing(2, "apple", None, 110)]
    assert resolve(Ref("apple", relation="leftmost"), close, w, h) is None


def test_candidates_skip_objects_mostly_covered_by_later_pastes() -> None:
    covered = thing(1, "mug", None, 100)
    covered.pixels = 1000  # 4000 pasted, three quarters hidden
    refs = {r.category for r, _ in candidates([covered, thing(2, "kettle", None, 400)], 640, 480, random.Random(0))}
    assert "kettle" in refs and "mug" not in refs


def test_phrases_read_as_the_synthetic_generator_writes_them() -> None:
    assert phrase(Ref("soda can", plural=True), 0) == "the soda cans"
    assert phrase(Ref("apple", colour="red"), 3) == "grab the red apple"
    assert phrase(Ref("mug", relation="next_to", landmark="bowl"), 1) == "the mug beside the bowl"
    assert phrase(Ref("mug", relation="left_of", landmark="bowl"), 0) == "the mug left of the bowl"


def test_pasting_labels_exactly_the_pixels_it_covers() -> None:
    canvas = np.zeros((120, 160, 3), np.uint8)
    labels = np.zeros((120, 160), np.int32)
    stamp = np.zeros((40, 40, 4), np.uint8)
    stamp[10:30, 10:30] = (255, 0, 0, 255)
    n = paste(canvas, labels, stamp, 7, random.Random(3), Settings(), allow_poisson=False)
    assert n == int((labels == 7).sum()) > 0
    ys, xs = np.nonzero(labels == 7)
    assert canvas[ys, xs, 0].mean() > 100  # red pasted where labelled
    assert canvas[labels != 7].max() < 120  # and little elsewhere (blur and shadow only)


@needs_packages
def test_wordnet_takes_the_sense_of_a_visible_thing() -> None:
    wn = WordNet()
    assert "container" in wn.hypernyms("mug")  # not the face, not the dupe
    assert "fruit" in wn.hypernyms("banana", FOOD)  # a food stamp's banana is the fruit
    assert "animal" in wn.hypernyms("dingo")
    assert wn.hypernyms("xyzzy") == []


@needs_packages
def test_composites_from_the_package_carry_boxes_their_label_maps_agree_with(tmp_path) -> None:
    from zsg_train.composite import make_dataset

    n = make_dataset(tmp_path, 6, 11, "train", [], True, 0.5, 0.0, 1)
    samples = [json.loads(line) for line in (tmp_path / "samples.jsonl").read_text().splitlines()]
    scenes = {json.loads(line)["scene"]: json.loads(line) for line in (tmp_path / "scenes.jsonl").read_text().splitlines()}
    assert n == len(samples) > 6
    for s in samples:
        objects = {o["id"]: o for o in scenes[s["scene"]]["objects"]}
        if s.get("absent"):
            assert s["boxes"] == [] and not any(s["ref"]["category"] == o["category"] for o in objects.values())
            continue
        assert s["boxes"] == [objects[i]["bbox"] for i in s["target_ids"]]
        for x1, y1, x2, y2 in s["boxes"]:
            assert 0 <= x1 < x2 <= s["width"] and 0 <= y1 < y2 <= s["height"]


def test_no_photograph_of_the_real_photo_set_is_a_composite_background() -> None:
    """Backgrounds come from wallpaper packages only; the evaluation photographs from others. A
    photograph in both would let training see an evaluation image."""
    from conftest import ROOT

    backgrounds = json.loads((ROOT / "training" / "zsg_train" / "backgrounds.json").read_text())["packages"]
    sources = json.loads((ROOT / "tests" / "data" / "real_photos" / "sources.json").read_text())
    background_packages = {k.split("=")[0] for k in backgrounds}
    photo_packages = {im["package"] for im in sources["images"]}
    assert background_packages and photo_packages and not background_packages & photo_packages
    # The pasted cut-outs come from a package of their own, none of the photographs' either.
    from zsg_train.stamps import PACKAGE as STAMPS

    assert STAMPS not in photo_packages
    background_files = {p.rsplit("/", 1)[-1].lower() for files in backgrounds.values() for p in files}
    photo_files = {im["path"].rsplit("/", 1)[-1].lower() for im in sources["images"]}
    assert not background_files & photo_files, background_files & photo_files
