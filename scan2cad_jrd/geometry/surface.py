"""Triangle-mesh surfaces: area-uniform samples and exact point-to-surface distances.

* :func:`sample_surface` — trimesh's area-weighted sampler (``trimesh.sample.sample_surface`` with
  its ``seed``), on the mesh exactly as given (``process=False``: no vertex merging).
* :func:`point_mesh_distance` — the unsigned distance of each point to the nearest triangle (Open3D's
  ``RaycastingScene.compute_distance``, exact point-to-triangle distance in float32).
"""
from __future__ import annotations

from typing import NamedTuple, Union

import numpy as np
import trimesh

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.structures._checks import as_array

SeedLike = Union[int, np.random.Generator, None]


class SurfaceSamples(NamedTuple):
    """points : (n, 3) float64 samples; face_index : (n,) int64 the triangle each lies on."""

    points: np.ndarray
    face_index: np.ndarray


def _mesh(vertices, faces) -> trimesh.Trimesh:
    v = as_array("vertices", vertices, np.float64, (None, 3))
    f = as_array("faces", faces, np.int64, (None, 3), finite=False)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces (F, 3) index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the triangles ``faces`` (F, 3) over ``vertices`` (V, 3)."""
    return float(_mesh(vertices, faces).area)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: SeedLike) -> SurfaceSamples:
    """``n`` area-uniform samples of the mesh ``vertices`` (V, 3), ``faces`` (F, 3).

    ``seed`` : an int or a :class:`numpy.random.Generator` (passed to trimesh; a generator advances).
    Raises ValueError for a mesh without area or a negative ``n``.
    """
    if int(n) != n or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    mesh = _mesh(vertices, faces)
    if not mesh.area > 0:
        raise ValueError(f"cannot sample a mesh with zero area ({len(mesh.faces)} faces)")
    pts, face = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return SurfaceSamples(np.asarray(pts, np.float64), np.asarray(face, np.int64))


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0) -> np.ndarray:
    """(N,) float64 distance of each of ``points`` (N, 3) to the mesh ``vertices`` (V, 3), ``faces``
    (F, 3). ``n_threads`` : Open3D threads (0: all; a pipeline worker passes 1)."""
    pts = as_array("points", points, np.float32, (None, 3))
    v = as_array("vertices", vertices, np.float32, (None, 3))
    f = as_array("faces", faces, np.uint32, (None, 3), finite=False)
    if len(pts) == 0:
        return np.zeros(0)
    if len(f) == 0:
        raise ValueError("cannot measure distances to a mesh without faces (shape (0, 3))")
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
    return scene.compute_distance(o3d.core.Tensor(pts), nthreads=int(n_threads)).numpy().astype(np.float64)
