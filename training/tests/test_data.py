"""Query sampling (plural oversampling draws plurals at the asked odds and nothing twice) and the boxes batches carry."""

import itertools
import random
from pathlib import Path

import torch
from zsg_train.data import GroundingData, Preprocess, batches, is_plural, pick_queries


def test_plural_weight_sets_the_odds_of_a_draw() -> None:
    rng = random.Random(1)
    sids = list(range(6))
    weights = [5.0, 1.0, 1.0, 1.0, 1.0, 1.0]  # query 0 is the plural
    draws = [pick_queries(sids, 1, weights, rng)[0] for _ in range(6000)]
    # Odds 5 : 1 : ... : 1 -> 5 / 10 of single draws; uniform would give 1 / 6.
    assert abs(draws.count(0) / len(draws) - 0.5) < 0.03
    uniform = [pick_queries(sids, 1, [1.0] * 6, rng)[0] for _ in range(6000)]
    assert abs(uniform.count(0) / len(uniform) - 1 / 6) < 0.03


def test_weighted_draws_are_without_replacement_and_uniform_matches_rng_sample() -> None:
    rng = random.Random(2)
    for _ in range(200):
        got = pick_queries(list(range(5)), 3, [3.0, 1.0, 1.0, 2.0, 1.0], rng)
        assert len(got) == 3 and len(set(got)) == 3
    assert pick_queries(list(range(5)), 9, [2.0] * 5, random.Random(3)) == random.Random(3).sample(range(5), 5)


def test_a_query_with_several_boxes_is_plural() -> None:
    assert is_plural({"boxes": [[0, 0, 1, 1], [2, 2, 3, 3]]})
    assert is_plural({"boxes": [[0, 0, 1, 1]], "target_kind": "plural"})
    assert not is_plural({"boxes": [[0, 0, 1, 1]], "target_kind": "spatial"})


def test_plural_weight_raises_the_share_of_plural_queries_in_batches(tiny_data: Path, words) -> None:
    data = GroundingData(tiny_data, Preprocess(), words)

    def share(weight: float) -> float:
        ids = [i for b in itertools.islice(batches(data, 4, random.Random(5), True, 3, weight), 150) for i in b.sample_ids]
        return sum(is_plural(data.samples[i]) for i in ids) / len(ids)

    base = sum(map(is_plural, data.samples)) / len(data.samples)
    assert 0 < base < 0.5, "the tiny set must hold some plural queries for this test"
    assert abs(share(1.0) - base) < 0.02
    assert share(4.0) > 2 * base  # 2 of 12 images hold a plural: odds 4 give about 0.15


def test_batches_carry_each_querys_object_boxes_through_augmentation(tiny_data: Path, words) -> None:
    data = GroundingData(tiny_data, Preprocess(), words)
    seen_plural = 0
    for b in itertools.islice(batches(data, 4, random.Random(6), True, 3, 4.0), 40):
        assert b.plural.tolist() == [is_plural(data.samples[i]) for i in b.sample_ids]
        for k, sid in enumerate(b.sample_ids):
            n = len(data.samples[sid]["boxes"])
            real, pad = b.instances[k, :n], b.instances[k, n:]
            assert (real[:, 2:] > real[:, :2]).all() and pad.abs().sum() == 0
            # Cropped and flipped with the image, the objects' boxes still make up the answer box.
            union = torch.cat([real[:, :2].min(0).values, real[:, 2:].max(0).values])
            assert torch.allclose(union, b.targets[k], atol=1e-6)
            seen_plural += n > 1
    assert seen_plural >= 5
