"""The COCO detector's class heat-maps as a cue the query selects: a query's words pick the class
they name, the named class's map is hot on that object in a real photograph, a network answers the
same from cached heat as from the image, and growing the cue into a trained network changes none
of its answers until it learns to use it; withheld visual features (training only) leave the head
the cue and the phrase."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch
from conftest import ROOT
from zsg_train.centernet import CLASS_WORDS, ClassHeat, package_dir
from zsg_train.data import to_tensor
from zsg_train.model import ClassCues, ModelConfig, ZSGNet, class_word_vectors, grow
from zsg_train.words import glove_subset, tokenize

needs_package = pytest.mark.skipif(not (package_dir() / "models" / "centernet.json").exists(), reason="the detector's npm package is missing: run `make venv-train`")
HALF = ROOT / "tests" / "data" / "real_photos" / "val"


def query_vectors(*queries: str) -> torch.Tensor:
    """[Q, T, 50]: the queries' GloVe vectors, zero-padded (and zero for unknown words, as served)."""
    words = glove_subset(0, sorted({t for q in queries for t in tokenize(q)}))
    row = words.index()
    t = max(len(tokenize(q)) for q in queries)
    out = np.zeros((len(queries), t, 50), np.float32)
    for i, q in enumerate(queries):
        for j, w in enumerate(tokenize(q)):
            if w in row:
                out[i, j] = words.vectors[row[w]]
    return torch.from_numpy(out)


def cls(word: str) -> int:
    return next(i for i, ws in enumerate(CLASS_WORDS) if ws == [word])


def test_a_query_weighs_most_the_class_its_words_name() -> None:
    cues = ClassCues(class_word_vectors(50))
    with torch.no_grad():
        w = cues.weights(query_vectors("the dog on the left", "the man", "the xyzzy"))
    assert int(w[0].argmax()) == cls("dog") and float(w[0, cls("dog")]) > 0.8
    # A near word names its class too (GloVe: "man" is near "person").
    assert int(w[1].argmax()) == cls("person") and float(w[1, cls("person")]) > 0.5
    # A word without a vector names nothing.
    assert float(w[2].max()) < 0.5


@needs_package
def test_the_named_class_map_is_hot_on_that_object_in_a_real_photograph() -> None:
    sample = next(json.loads(line) for line in (HALF / "samples.jsonl").open() if json.loads(line)["query"] == "the silver car")
    rgb = cv2.cvtColor(cv2.imread(str(HALF / sample["image"])), cv2.COLOR_BGR2RGB)
    heat = ClassHeat(32).eval()
    with torch.no_grad():
        maps = heat(to_tensor(cv2.resize(rgb, (224, 224))[None]))
    assert maps.shape == (1, 80, 32, 32)
    # The car fills a tenth of the street scene, among signs, a person and buildings.
    car = maps[0, cls("car")]
    y, x = divmod(int(car.argmax()), 32)
    x0, y0, x1, y1 = sample["boxes"][0]
    assert x0 <= (x + 0.5) / 32 * sample["width"] <= x1 and y0 <= (y + 0.5) / 32 * sample["height"] <= y1
    # And hotter there than any class but the few it resembles (a wrong class order fails here).
    assert int((maps[0, :, y, x] > car[y, x]).sum()) <= 2


@needs_package
def test_class_cues_grown_into_a_network_change_none_of_its_answers_and_cached_heat_answers_the_same() -> None:
    torch.manual_seed(0)
    old = ZSGNet(replace(ModelConfig.lite(), image_size=256), pretrained=False).eval()
    new = grow(old, replace(old.cfg, class_cues=True)).eval()
    x = torch.rand(2, 3, 256, 256)
    q = query_vectors("the dog", "the red cup on the left", "the man")
    owner = torch.tensor([0, 0, 1])
    with torch.no_grad():
        a0, r0 = old.fuse_and_score([f[owner] for f in old.visual(x)], old.sentence(q, torch.tensor([2, 6, 2])))
        direct = new.visual(x)
        cached = new.visual(x, heat=new.class_heat(x))
        a1, r1 = new.fuse_and_score([f[owner] for f in direct], new.sentence(q, torch.tensor([2, 6, 2])), new.class_weights(q))
    assert torch.equal(a0, a1) and torch.equal(r0, r1)
    for a, b in zip(direct, cached):
        assert torch.allclose(a, b, atol=1e-6)


def test_visual_dropout_withholds_a_querys_visual_features_in_training_only() -> None:
    torch.manual_seed(0)
    # Without relations and colour channels, which are computed from the image and stay.
    net = ZSGNet(replace(ModelConfig.lite(), image_size=128, relations=False, colour_input=False), pretrained=False)
    for p in net.head.parameters():  # a fresh head answers its prior everywhere: give it weights
        torch.nn.init.normal_(p, std=0.1)
    x = torch.rand(1, 3, 128, 128)
    q = query_vectors("the dog")
    lang = net.sentence(q, torch.tensor([2]))
    feats = net.visual(x)
    other = [f.clone() for f in feats]
    ch = net.cfg.fpn_channels
    for f in other:
        f[:, :ch] = torch.rand_like(f[:, :ch])  # other visual features, the rest as before
    net.visual_dropout = 1.0
    with torch.no_grad():
        net.train()
        withheld = [net.fuse_and_score(fs, lang)[0] for fs in (feats, other)]
        net.eval()
        seen = [net.fuse_and_score(fs, lang)[0] for fs in (feats, other)]
    assert torch.equal(withheld[0], withheld[1]), "with every query's features withheld, the image's features cannot matter"
    assert not torch.allclose(seen[0], seen[1]), "evaluation sees the features"
