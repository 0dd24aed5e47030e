"""Resampling a point set to N: the padding rule, the generator draws it makes, seeded determinism."""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.geometry.resample import random_subsets, resample, resample_indices


def _points(k: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(k, 3))


def test_subset_is_distinct_sorted_and_the_choice_draw():
    idx = resample_indices(100, 30, np.random.default_rng(7))
    assert idx.shape == (30,) and len(np.unique(idx)) == 30 and np.all(np.diff(idx) > 0)
    # exactly the documented draw (what the training/eval paths relied on before)
    np.testing.assert_array_equal(idx, np.sort(np.random.default_rng(7).choice(100, 30, replace=False)))
    raw = resample_indices(100, 30, np.random.default_rng(7), sort=False)
    np.testing.assert_array_equal(raw, np.random.default_rng(7).choice(100, 30, replace=False))


def test_padding_keeps_every_point_then_draws_repeats():
    pts = _points(10)
    out = resample(pts, 25, np.random.default_rng(3))
    assert out.shape == (25, 3)
    np.testing.assert_array_equal(out[:10], pts)  # every point once, in input order
    extra = np.random.default_rng(3).choice(10, 15, replace=True)
    np.testing.assert_array_equal(out[10:], pts[extra])
    # padding adds no new positions: same bounding box, same canonical normalisation
    np.testing.assert_array_equal(out.min(0), pts.min(0))
    np.testing.assert_array_equal(out.max(0), pts.max(0))


def test_exactly_n_is_a_permutation_when_padding():
    rng = np.random.default_rng(4)
    idx = resample_indices(12, 12, rng, sort=False)
    assert sorted(idx.tolist()) == list(range(12))
    np.testing.assert_array_equal(resample_indices(12, 12, 4), np.arange(12))


def test_at_most_n_returns_the_input_and_leaves_the_generator_alone():
    pts = _points(10)
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    assert resample(pts, 10, rng, pad=False) is pts
    assert resample(pts, 50, rng, pad=False) is pts
    assert rng.bit_generator.state == before
    np.testing.assert_array_equal(resample_indices(10, 50, rng, pad=False), np.arange(10))
    thinned = resample(pts, 4, rng, pad=False)
    assert thinned.shape == (4, 3)


def test_seeded_determinism_int_seed_equals_generator():
    pts = _points(500, 1)
    a = resample(pts, 64, 11)
    np.testing.assert_array_equal(a, resample(pts, 64, 11))
    np.testing.assert_array_equal(a, resample(pts, 64, np.random.default_rng(11)))
    assert not np.array_equal(a, resample(pts, 64, 12))


def test_any_array_indexed_along_its_first_axis():
    labels = np.arange(20) * 3
    out = resample(labels, 8, 2)
    assert out.shape == (8,) and set(out.tolist()) <= set(labels.tolist())


def test_bad_counts():
    with pytest.raises(ValueError, match="empty"):
        resample(np.zeros((0, 3)), 5, 0)
    with pytest.raises(ValueError, match=">= 0"):
        resample_indices(5, -1, 0)
    assert resample(np.zeros((0, 3)), 5, 0, pad=False).shape == (0, 3)


def test_random_subsets_match_a_row_by_row_reference():
    got = random_subsets(np.random.default_rng(9), 6, 40, 15)
    assert got.shape == (6, 15)
    keys = np.random.default_rng(9).random((6, 40))
    for row, k in zip(got, keys):
        assert len(set(row.tolist())) == 15 and row.min() >= 0 and row.max() < 40
        np.testing.assert_array_equal(row, np.argsort(k)[:15])
    with pytest.raises(ValueError, match="n <= k"):
        random_subsets(np.random.default_rng(0), 2, 5, 6)
