"""Z rotations and 4x4 transforms: known answers, hand-written references, batching, round trips."""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.geometry.transforms import apply_transform, rotation_z, yaw_transform


def _rot_z_reference(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_rotation_z_quarter_turn_known_answer():
    r = rotation_z(np.pi / 2)
    assert r.shape == (3, 3) and r.dtype == np.float64
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)  # counter-clockwise
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(r @ [0.3, -0.2, 0.7], [0.2, 0.3, 0.7], atol=1e-15)  # Z untouched
    np.testing.assert_array_equal(rotation_z(0.0), np.eye(3))


def test_rotation_z_matches_cos_sin_to_one_rounding_step():
    angles = np.random.default_rng(0).uniform(-4 * np.pi, 4 * np.pi, 500)
    for a in angles:
        np.testing.assert_allclose(rotation_z(a), _rot_z_reference(a), rtol=0, atol=4.5e-16)


def test_rotation_z_batched_equals_one_by_one_and_composes():
    a = np.random.default_rng(1).uniform(-np.pi, np.pi, (4, 5))
    r = rotation_z(a)
    assert r.shape == (4, 5, 3, 3)
    for idx in np.ndindex(a.shape):
        np.testing.assert_array_equal(r[idx], rotation_z(a[idx]))
    x, y = a[0, 0], a[1, 1]
    np.testing.assert_allclose(rotation_z(x) @ rotation_z(y), rotation_z(x + y), atol=1e-15)
    np.testing.assert_allclose(rotation_z(x) @ rotation_z(-x), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-15)


def test_rotation_z_rejects_non_finite():
    with pytest.raises(ValueError, match="finite"):
        rotation_z([0.0, np.nan])


def test_yaw_transform_known_answer_and_inverse():
    m = yaw_transform(np.pi / 2, (1.0, 2.0, 3.0), 2.0)
    np.testing.assert_allclose(apply_transform(m, [[1.0, 0.0, 0.0]]), [[1.0, 4.0, 3.0]], atol=1e-15)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])
    pts = np.random.default_rng(2).normal(size=(50, 3))
    np.testing.assert_allclose(apply_transform(np.linalg.inv(m), apply_transform(m, pts)), pts, atol=1e-13)
    np.testing.assert_array_equal(yaw_transform(0.3)[:3, :3], rotation_z(0.3))


def test_yaw_transform_batched():
    rng = np.random.default_rng(3)
    yaw, t, s = rng.uniform(-3, 3, 6), rng.normal(size=(6, 3)), rng.uniform(0.5, 2, 6)
    m = yaw_transform(yaw, t, s)
    assert m.shape == (6, 4, 4)
    for i in range(6):
        np.testing.assert_array_equal(m[i], yaw_transform(yaw[i], t[i], s[i]))


def test_apply_transform_matches_homogeneous_reference():
    rng = np.random.default_rng(4)
    m = np.eye(4)
    m[:3, :3] = rng.normal(size=(3, 3))
    m[:3, 3] = rng.normal(size=3)
    pts = rng.normal(size=(40, 3))
    ref = np.array([(m @ np.r_[p, 1.0])[:3] for p in pts])  # one point at a time, homogeneous
    np.testing.assert_allclose(apply_transform(m, pts), ref, atol=1e-13)
    np.testing.assert_array_equal(apply_transform(np.eye(4), pts), pts)
    assert apply_transform(m, np.zeros((0, 3))).shape == (0, 3)


def test_apply_transform_batched_equals_loop():
    rng = np.random.default_rng(5)
    ms = yaw_transform(rng.uniform(-3, 3, 3), rng.normal(size=(3, 3)), rng.uniform(0.5, 2, 3))
    pts = rng.normal(size=(3, 20, 3))
    out = apply_transform(ms, pts)
    for i in range(3):
        np.testing.assert_array_equal(out[i], apply_transform(ms[i], pts[i]))


def test_apply_transform_shape_errors():
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        apply_transform(np.eye(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        apply_transform(np.eye(4), np.zeros((2, 2)))
