"""Mesh surface samples and point-to-mesh distances: known answers on a box, a slow exact reference,
seeded determinism."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.geometry.surface import point_mesh_distance, sample_surface, surface_area


def _box(extents=(1.0, 2.0, 3.0)):
    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _segment_distance(p, a, b):
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(p - (a + t * (b - a)))


def _point_triangle_distance(p, a, b, c):
    """Exact distance from p to triangle abc: to its plane when p projects inside the triangle, else
    to the nearest of its three edges."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    q = p - ((p - a) @ n) * n
    if all(np.cross(y - x, q - x) @ n >= 0 for x, y in ((a, b), (b, c), (c, a))):
        return abs((p - a) @ n)
    return min(_segment_distance(p, a, b), _segment_distance(p, b, c), _segment_distance(p, c, a))


def test_samples_lie_on_their_faces_and_are_area_uniform():
    v, f = _box()
    s = sample_surface(v, f, 60000, seed=0)
    assert s.points.shape == (60000, 3) and s.face_index.shape == (60000,) and s.face_index.dtype == np.int64
    # each sample lies in the plane of the triangle it came from
    tri = v[f[s.face_index]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ij,ij->i", s.points - tri[:, 0], n), 0.0, atol=1e-12)
    # face pairs of a 1 x 2 x 3 box have areas 6, 3, 2 (of 11): shares within 1 %
    on = np.isclose(np.abs(s.points), [0.5, 1.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(on.mean(0), [6 / 11, 3 / 11, 2 / 11], atol=0.01)
    assert surface_area(v, f) == pytest.approx(22.0, rel=1e-12)


def test_sampling_is_seeded():
    v, f = _box()
    a = sample_surface(v, f, 500, seed=3)
    b = sample_surface(v, f, 500, seed=3)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.face_index, b.face_index)
    assert not np.array_equal(a.points, sample_surface(v, f, 500, seed=4).points)
    rng = np.random.default_rng(5)
    first = sample_surface(v, f, 100, rng).points
    assert not np.array_equal(first, sample_surface(v, f, 100, rng).points)  # a generator advances


def test_sampling_bad_input():
    v, f = _box()
    with pytest.raises(ValueError, match="zero area"):
        sample_surface(np.zeros((3, 3)), [[0, 1, 2]], 10, 0)
    with pytest.raises(ValueError, match="index vertices"):
        sample_surface(v, f + 100, 10, 0)
    with pytest.raises(ValueError, match="non-negative"):
        sample_surface(v, f, -1, 0)


def test_distance_known_answers_on_a_box():
    v, f = _box((1.0, 1.0, 1.0))
    pts = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.5, 1.5, 1.5], [0.5, 0.2, -0.1], [0.0, -0.7, 0.0]])
    d = point_mesh_distance(pts, v, f)
    np.testing.assert_allclose(d, [1.5, 0.5, np.sqrt(3.0), 0.0, 0.2], atol=2e-7)
    assert d.dtype == np.float64
    np.testing.assert_array_equal(point_mesh_distance(pts, v, f, n_threads=1), d)
    assert point_mesh_distance(np.zeros((0, 3)), v, f).shape == (0,)


def test_distance_matches_a_slow_exact_reference():
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.8)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    v = v * [1.0, 0.6, 1.3]  # not a sphere any more
    pts = np.random.default_rng(0).normal(size=(60, 3))
    ref = np.array([min(_point_triangle_distance(p, *v[t]) for t in f) for p in pts])
    np.testing.assert_allclose(point_mesh_distance(pts, v, f), ref, rtol=0, atol=2e-6)
