"""Every word `zsg synth` can put in a query exists in GloVe 6B, so no query embeds to zeros."""

from __future__ import annotations

import json

from conftest import glove_words, run


def test_generator_vocabulary_is_in_glove(zsg) -> None:
    vocab = run(zsg, "synth", "--print-vocab").split()
    assert len(vocab) > 60
    missing = [w for w in vocab if w not in glove_words()]
    assert not missing, f"not in GloVe 6B: {missing}"


def test_generated_queries_use_only_glove_words(zsg, tmp_path) -> None:
    out = tmp_path / "ds"
    run(zsg, "synth", "--out", out, "--scenes", "30", "--seed", "2", "--size", "160x120", "--split", "test", "--synonym-twins", "1")
    samples = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()]
    assert any(s["heldout_words"] for s in samples)
    words = {w for s in samples for w in s["query"].split()}
    assert words <= glove_words(), words - glove_words()
