"""Sampling helpers for deformation training: random source–target pairs and box-part sources.

A *target sampler* is a callable ``sampler(rng, n) -> (n, N, 3) float32`` that draws ``n`` target
clouds using only the given ``numpy.random.Generator`` (so a training run that stores the
generator's state can be resumed exactly).
"""
from __future__ import annotations

from typing import Callable, Optional, Tuple

import numpy as np

from scan2cad_jrd.geometry.resample import random_subsets
from scan2cad_jrd.structures._checks import as_array
from scan2cad_jrd.structures.source_batch import SourceGeometry

TargetSampler = Callable[[np.random.Generator, int], np.ndarray]


def array_target_sampler(targets: np.ndarray, n_points: Optional[int] = None) -> TargetSampler:
    """A sampler drawing random rows of ``targets`` (T, N, 3) float32, with replacement.

    n_points : if given (<= N), each drawn cloud is a random subset of that many of its points.
    """
    targets = as_array("targets", targets, np.float32, (None, None, 3))
    t, n, _ = targets.shape
    if t == 0 or n == 0:
        raise ValueError(f"targets must hold at least one non-empty cloud, got shape {targets.shape}")
    if n_points is not None and not 1 <= n_points <= n:
        raise ValueError(f"n_points must lie in 1..{n}, got {n_points}")

    def sample(rng: np.random.Generator, count: int) -> np.ndarray:
        rows = rng.integers(0, t, size=count)
        if n_points is None or n_points == n:
            return targets[rows]
        return targets[rows[:, None], random_subsets(rng, count, n, n_points)]

    return sample


def sample_source_ids(rng: np.random.Generator, n_sources: int, count: int) -> np.ndarray:
    """(count,) int64 source ids drawn uniformly with replacement."""
    if n_sources < 1 or count < 0:
        raise ValueError(f"need n_sources >= 1 and count >= 0, got {n_sources}, {count}")
    return rng.integers(0, n_sources, size=count).astype(np.int64)


def sample_box_surfaces(
    centers: np.ndarray, half_extents: np.ndarray, n_samples: int, seed
) -> Tuple[np.ndarray, np.ndarray]:
    """Sample the surfaces of P axis-aligned boxes, area-weighted.

    centers, half_extents : (P, 3); n_samples : total count; seed : int or Generator.
    Returns ``(points (n_samples, 3) float64, part (n_samples,) int64)``, sorted by part.
    """
    rng = np.random.default_rng(seed)
    c = as_array("centers", centers, np.float64, (None, 3))
    h = as_array("half_extents", half_extents, np.float64, (len(c), 3))
    if len(c) == 0 or np.any(h <= 0):
        raise ValueError(f"need >= 1 box with positive half-extents, got half_extents shape {h.shape}")
    # Face pair along axis k has area 4 * h_i * h_j (i, j the other two axes); 2 faces per axis.
    other = np.array([[1, 2], [0, 2], [0, 1]])
    area = 4.0 * h[:, other[:, 0]] * h[:, other[:, 1]]  # (P, 3) one face per axis
    w = np.repeat(area, 2, axis=1).reshape(-1)  # (P*6,) faces (axis k, sign -, +)
    face = np.sort(rng.choice(len(w), size=n_samples, p=w / w.sum()))
    part = face // 6
    axis = (face % 6) // 2
    sign = np.where(face % 2 == 0, -1.0, 1.0)
    u = rng.uniform(-1.0, 1.0, size=(n_samples, 3))
    u[np.arange(n_samples), axis] = sign
    return c[part] + h[part] * u, part.astype(np.int64)


def box_source_geometry(
    centers: np.ndarray,
    half_extents: np.ndarray,
    n_samples: int,
    seed,
    projection: Optional[np.ndarray] = None,
    symmetry_plane: Optional[np.ndarray] = None,
) -> SourceGeometry:
    """A :class:`SourceGeometry` whose parts are the boxes themselves (synthetic tests, benchmarks).

    centers, half_extents : (P, 3); projection : (6P, 6P) or None for the identity (no contacts);
    symmetry_plane : (4,) or None.
    """
    pts, part = sample_box_surfaces(centers, half_extents, n_samples, seed)
    p = len(np.asarray(centers))
    default = np.concatenate([np.asarray(centers, np.float64), np.asarray(half_extents, np.float64)], axis=1)
    proj = np.eye(6 * p, dtype=np.float32) if projection is None else projection
    return SourceGeometry(
        samples=pts.astype(np.float32),
        sample_part=part,
        default_params=default.astype(np.float32),
        projection=proj,
        symmetry_plane=symmetry_plane,
    )


__all__ = [
    "TargetSampler",
    "array_target_sampler",
    "sample_source_ids",
    "sample_box_surfaces",
    "box_source_geometry",
]
