"""Seeded RANSAC planes: known answers, reproducibility, small planes, planarity, layer merging."""
import numpy as np
import pytest

from scan2cad_jrd.geometry.planes import (
    PlaneSearchConfig,
    Surface,
    angle_deg,
    extract_planes,
    fit_plane,
    merge_layers,
    ransac_plane,
    shoulder_ratio,
)


def _tilted_plane(rng, n, normal, d, sigma):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.cross(normal, [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-2, 2, (n, 2))
    return ab[:, :1] * u + ab[:, 1:] * v + normal * (d + rng.normal(0, sigma, (n, 1)))


def test_fit_plane_known_answer():
    rng = np.random.default_rng(0)
    pts = _tilted_plane(rng, 500, [1.0, 2.0, 3.0], 0.7, 0.0)
    n, d = fit_plane(pts)
    assert angle_deg(n, np.array([1.0, 2.0, 3.0]) / np.sqrt(14)) < 1e-6
    assert abs(d * np.sign(n @ [1, 2, 3]) - 0.7) < 1e-9


def test_ransac_recovers_a_noisy_plane_among_outliers():
    rng = np.random.default_rng(1)
    truth = np.array([0.2, -0.3, 0.93])
    truth /= np.linalg.norm(truth)
    pts = np.concatenate([_tilted_plane(rng, 6000, truth, 0.4, 0.004), rng.uniform(-2, 2, (6000, 3))])
    fit = ransac_plane(pts, PlaneSearchConfig(distance_threshold=0.02), np.random.default_rng(5))
    assert angle_deg(fit.normal, truth) < 0.3
    assert abs(fit.d * np.sign(fit.normal @ truth) - 0.4) < 0.003
    assert np.mean(fit.inliers < 6000) > 0.97 and len(fit.inliers) > 0.97 * 6000


def test_extraction_is_reproducible_and_finds_a_small_plane():
    rng = np.random.default_rng(2)
    floor = _tilted_plane(rng, 20000, [0, 0, 1.0], 0.0, 0.003)
    wall = np.c_[rng.uniform(-2, 2, 500), np.full(500, 2.0) + rng.normal(0, 0.003, 500), rng.uniform(0, 1, 500)]
    clutter = rng.uniform([-2, -2, 0.1], [2, 2, 1.5], (4000, 3))  # a volume, no plane
    pts = np.concatenate([floor, wall, clutter])  # the wall holds 2 % of the points
    cfg = PlaneSearchConfig(distance_threshold=0.02, min_inlier_fraction=0.015)
    a, b = extract_planes(pts, cfg), extract_planes(pts, cfg)
    assert [(s.normal.tolist(), s.d, s.count) for s in a] == [(s.normal.tolist(), s.d, s.count) for s in b]
    assert angle_deg(a[0].normal, np.array([0, 0, 1.0])) < 0.2
    assert any(angle_deg(s.normal, np.array([0, 1.0, 0])) < 1.0 and abs(abs(s.d) - 2.0) < 0.01 for s in a)
    # every plane found is the floor or the wall: the clutter volume yields none
    assert all(angle_deg(s.normal, np.array([0, 0, 1.0])) < 1 or angle_deg(s.normal, np.array([0, 1.0, 0])) < 1
               for s in a)


@pytest.mark.parametrize("sigma,expect", [(1.0, 0.40), (1.5, 0.64)])
def test_shoulder_ratio_of_gaussian_noise(sigma, expect):
    d = np.abs(np.random.default_rng(3).normal(0, sigma * 0.02, 200000))
    assert shoulder_ratio(d, 0.02) == pytest.approx(expect, abs=0.02)


def test_shoulder_ratio_of_a_volume():
    d = np.abs(np.random.default_rng(4).uniform(-1, 1, 200000))
    assert shoulder_ratio(d, 0.02) == pytest.approx(1.0, abs=0.03)


def test_merge_layers():
    cfg = PlaneSearchConfig(layer_merge_distance=0.08)
    z = np.array([0, 0, 1.0])
    layers = [Surface(z, 5.0, 5.0, 5.0, 100), Surface(-z, -4.95, -4.95, -4.95, 300), Surface(z, 4.6, 4.6, 4.6, 50),
              Surface(np.array([1.0, 0, 0]), 5.0, 5.0, 5.0, 10)]
    out = merge_layers(layers, cfg)
    assert len(out) == 3
    assert out[0].d == pytest.approx(4.95) and out[0].d_lo == pytest.approx(4.95) and out[0].d_hi == pytest.approx(5.0)
    assert out[0].count == 400
    np.testing.assert_array_equal(out[0].inliers(np.array([[0, 0, 4.94], [0, 0, 5.015], [0, 0, 4.9]]), 0.02), [0, 1])
