"""The shared normalisation: known answers, round trips, and the batched form equal cloud by cloud."""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.geometry.canonical import fit_normalization, normalize_points


def test_known_answer_and_round_trip():
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 2.0], [1.0, 0.5, 2.0]])
    norm = fit_normalization(pts)
    np.testing.assert_array_equal(norm.center, [1.0, 1.0, 1.0])
    assert isinstance(norm.scale, float) and norm.scale == pytest.approx(2 * np.sqrt(3), rel=1e-15)
    can = norm.apply(pts)
    assert np.linalg.norm(can.max(0) - can.min(0)) == pytest.approx(1.0, rel=1e-15)
    np.testing.assert_allclose(norm.invert(can), pts, atol=1e-15)
    h = np.c_[pts, np.ones(3)]
    np.testing.assert_allclose((h @ norm.canonical_from_world.T)[:, :3], can, atol=1e-15)
    np.testing.assert_allclose(norm.world_from_canonical @ norm.canonical_from_world, np.eye(4), atol=1e-15)


def test_batch_equals_cloud_by_cloud_exactly():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 200, 3)) * rng.uniform(0.1, 10, (5, 1, 3)) + rng.normal(size=(5, 1, 3))
    can, norm = normalize_points(pts)
    assert can.shape == pts.shape and norm.center.shape == (5, 3) and norm.scale.shape == (5,)
    for i in range(5):
        c_i, n_i = normalize_points(pts[i])
        np.testing.assert_array_equal(can[i], c_i)
        np.testing.assert_array_equal(norm.center[i], n_i.center)
        assert norm.scale[i] == n_i.scale
    np.testing.assert_allclose(norm.invert(can), pts, atol=1e-13)


def test_bad_input():
    with pytest.raises(ValueError, match="empty"):
        fit_normalization(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="coincide"):
        fit_normalization(np.stack([np.random.default_rng(1).normal(size=(10, 3)), np.ones((10, 3))]))
    with pytest.raises(ValueError, match="NaN"):
        fit_normalization([[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        fit_normalization(np.zeros((4, 2)))
