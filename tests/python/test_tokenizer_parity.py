"""The server (`zsg tokenize`) and the training code tokenise and look up words identically."""

from __future__ import annotations

import json
import sys

from conftest import ROOT, run

sys.path.insert(0, str(ROOT / "training"))
from zsg_train.words import WordVectors, tokenize  # noqa: E402

FIXTURE = ROOT / "target" / "fixture-bundle"
CASES = json.loads((ROOT / "tests" / "data" / "tokenizer_cases.json").read_text(encoding="utf-8"))


def test_shared_cases_in_python() -> None:
    for c in CASES:
        assert tokenize(c["text"]) == c["tokens"], c["text"]


def test_rust_and_python_agree_on_tokens_and_word_rows(zsg) -> None:
    assert (FIXTURE / "manifest.json").exists(), "run `make fixture`"
    texts = [c["text"] for c in CASES] + ["grab the leftmost cereal box", "the zqxj mug beside the flashlight please"]
    lines = run(zsg, "tokenize", "--model", FIXTURE, *texts).splitlines()
    words = WordVectors.load(FIXTURE, 50)
    idx = words.index()
    assert len(lines) == len(texts)
    for text, line in zip(texts, lines):
        got = json.loads(line)
        assert got["text"] == text
        assert got["tokens"] == tokenize(text), text
        assert got["indices"] == [idx.get(t) for t in got["tokens"]], text
    assert any(i is None for line in lines for i in json.loads(line)["indices"]), "cases should include unknown words"
