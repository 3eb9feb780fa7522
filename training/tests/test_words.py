"""Word vectors: the 8-bit storage round-trips exactly and stays close to the float values, and
the object vocabulary holds every COCO and LVIS category name (compounds GloVe lacks included)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from zsg_train.words import WordVectors, dequantise_i8, object_names, object_vocabulary, quantise_i8, tokenize


def test_eight_bit_vectors_save_and_load_exactly_and_stay_within_half_a_step(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    raw = rng.normal(0, 1.5, (40, 50)).astype(np.float32)
    raw[3] = 0  # a word whose vector is all zeros keeps it
    q, scale = quantise_i8(raw)
    words = WordVectors([f"w{i}" for i in range(40)], dequantise_i8(q, scale), "i8")
    step = np.abs(raw).max(axis=1, keepdims=True) / 127
    assert (np.abs(words.vectors - raw) <= 0.5 * step * 1.002 + 1e-7).all()
    words.save(tmp_path)
    assert (tmp_path / "vectors.i8").stat().st_size == 40 * (2 + 50)
    back = WordVectors.load(tmp_path, 50)
    assert back.dtype == "i8" and back.words == words.words
    np.testing.assert_array_equal(back.vectors, words.vectors)
    np.testing.assert_array_equal(back.vectors[3], 0)


def test_the_object_vocabulary_has_a_vector_for_every_coco_and_lvis_name() -> None:
    words = object_vocabulary(1000, ["mug"])
    index = words.index()
    names = object_names()
    assert len(names["coco"]) == 80 and len(names["lvis_v1"]) == 1203
    missing = [n for key in ("coco", "lvis_v1", "everyday") for n in names[key] if not all(t in index for t in tokenize(n))]
    assert not missing, missing
    # A compound GloVe lacks ("dishtowel") points the way its parts do ("dish", "towel").
    v = words.vectors

    def cos(a: str, b: str) -> float:
        x, y = v[index[a]], v[index[b]]
        return float(x @ y / np.linalg.norm(x) / np.linalg.norm(y))

    assert cos("dishtowel", "towel") > 0.7 and cos("dishtowel", "towel") > cos("dishtowel", "airplane") + 0.3
    assert {"screwdriver", "scissors", "wrench", "pliers"} <= index.keys()
