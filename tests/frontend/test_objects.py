"""Canonicalisation of scanned objects and its inverse."""
import numpy as np
import pytest

from scan2cad_jrd.frontend.objects import canonicalize, recanonicalize, uncanonicalize, yaw_about_center
from scan2cad_jrd.geometry.canonical import normalize_points
from scan2cad_jrd.testing.box_rooms import random_rigid


def _similarity(seed):
    m = random_rigid(seed)
    m[:3, :3] *= 0.001 if seed % 2 else 1.0  # a unit scale in the chain (mm scans)
    return m


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_canonicalize_inverse_is_identity(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(500, 3)) * [0.4, 0.3, 0.5] + rng.uniform(-5, 5, 3)
    g = _similarity(seed)
    yaw = rng.uniform(-np.pi, np.pi)
    obj = canonicalize(pts, g, yaw, np.arange(500))
    np.testing.assert_allclose(obj.points_world(), pts, atol=1e-6, rtol=0)
    np.testing.assert_allclose(obj.to_canonical(pts), obj.points_canonical, atol=1e-9)
    np.testing.assert_allclose(obj.world_from_canonical @ obj.canonical_from_world, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(uncanonicalize(obj, obj.points_canonical), pts, atol=1e-6)
    # The canonical points are what the shared normalisation gives for the gravity+yaw aligned points.
    p_g = pts @ g[:3, :3].T + g[:3, 3]
    y = yaw_about_center(p_g, yaw)
    ref, _ = normalize_points(p_g @ y[:3, :3].T + y[:3, 3])
    np.testing.assert_allclose(obj.points_canonical, ref, atol=1e-12)
    lo, hi = obj.points_canonical.min(0), obj.points_canonical.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-12)


def test_yaw_turns_about_the_box_centre():
    pts = np.array([[1.0, 2.0, 0.0], [3.0, 2.0, 1.0], [1.0, 3.0, 0.5], [3.0, 3.0, 0.2]])
    m = yaw_about_center(pts, np.pi / 2)
    out = pts @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose((out[:, :2].min(0) + out[:, :2].max(0)) / 2, [2.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(out[1], [2.5, 3.5, 1.0], atol=1e-12)  # offset (+1, -0.5) turns to (+0.5, +1)
    np.testing.assert_allclose(out[:, 2], pts[:, 2])


def test_recanonicalize_keeps_the_world_points():
    rng = np.random.default_rng(5)
    pts = rng.random((200, 3)) * [1.0, 0.5, 0.8]
    obj = canonicalize(pts, random_rigid(9))
    obj2 = recanonicalize(obj, 0.7)
    assert obj2.yaw == pytest.approx(0.7)
    np.testing.assert_allclose(obj2.points_world(), pts, atol=1e-6)
    assert not np.allclose(obj2.points_canonical, obj.points_canonical)


def test_canonicalize_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        canonicalize(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="coincide"):
        canonicalize(np.ones((4, 3)))
    with pytest.raises(ValueError, match="instance_index"):
        canonicalize(np.random.default_rng(0).random((4, 3)), instance_index=np.arange(3))
