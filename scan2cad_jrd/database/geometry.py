"""Per-source deformation geometry: part boxes, per-part surface samples, box-local coordinates.

A point ``x`` of part ``p`` has box-local coordinate ``u = (x - c_p) / h_p`` and deforms to
``c'_p + h'_p * u`` (see :mod:`scan2cad_jrd.structures.source_batch`), so a deformed shape is linear
in the part parameters. Degenerate box axes (``h = 0``, e.g. a flat panel) get a minimum
half-extent first so ``u`` stays finite.
"""
from __future__ import annotations

from typing import List, NamedTuple, Sequence

import numpy as np

from scan2cad_jrd.geometry.surface import sample_surface
from scan2cad_jrd.structures.cad_source import CADSource, PartMesh


class PartBoxes(NamedTuple):
    """Axis-aligned part boxes.

    centers : (P, 3) float64; half_extents : (P, 3) float64 (>= the minimum half-extent);
    thickened : (P,) bool, True where an axis was below the minimum and was raised to it.
    """

    centers: np.ndarray
    half_extents: np.ndarray
    thickened: np.ndarray


class PartSamples(NamedTuple):
    """Surface samples grouped by part.

    points : (S, 3) float64; part : (S,) int64 part index; face : (S,) int64 face index inside the part.
    """

    points: np.ndarray
    part: np.ndarray
    face: np.ndarray


def part_boxes(parts: Sequence[PartMesh], *, min_half_extent: float) -> PartBoxes:
    """Axis-aligned box of each part's vertices, every half-extent at least ``min_half_extent`` (> 0)."""
    if min_half_extent <= 0:
        raise ValueError(f"min_half_extent must be > 0, got {min_half_extent}")
    lo = np.stack([m.vertices.min(0) for m in parts])
    hi = np.stack([m.vertices.max(0) for m in parts])
    half = (hi - lo) / 2.0
    thin = half < min_half_extent
    return PartBoxes((lo + hi) / 2.0, np.where(thin, min_half_extent, half), thin.any(axis=1))


def part_areas(parts: Sequence[PartMesh]) -> np.ndarray:
    """(P,) float64 surface area of each part."""
    out = np.zeros(len(parts))
    for i, m in enumerate(parts):
        if len(m.faces):
            tri = m.vertices[m.faces]
            out[i] = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    return out


def allocate_samples(areas: np.ndarray, n_total: int, min_per_part: int) -> np.ndarray:
    """(P,) int64 sample counts summing to ``n_total``: ``min_per_part`` each, the rest by area
    (largest-remainder rounding, ties to the lower index, so the split is deterministic)."""
    areas = np.asarray(areas, np.float64)
    p = len(areas)
    if p == 0:
        raise ValueError("allocate_samples needs at least one part (areas shape (0,))")
    if min_per_part * p > n_total:
        raise ValueError(f"{n_total} samples cannot give {p} parts {min_per_part} each")
    rest = n_total - min_per_part * p
    w = areas / areas.sum() if areas.sum() > 0 else np.full(p, 1.0 / p)
    share = w * rest
    base = np.floor(share).astype(np.int64)
    short = rest - int(base.sum())
    order = np.lexsort((np.arange(p), -(share - base)))
    base[order[:short]] += 1
    return base + min_per_part


def sample_parts(parts: Sequence[PartMesh], n_total: int, *, min_per_part: int, seed: int) -> PartSamples:
    """``n_total`` surface samples spread over the parts by area (at least ``min_per_part`` each),
    drawn with trimesh's area-weighted sampler from one seeded generator (deterministic)."""
    rng = np.random.default_rng(seed)
    counts = allocate_samples(part_areas(parts), n_total, min_per_part)
    pts: List[np.ndarray] = []
    part: List[np.ndarray] = []
    face: List[np.ndarray] = []
    for i, (m, k) in enumerate(zip(parts, counts)):
        s = sample_surface(m.vertices, m.faces, int(k), rng)
        pts.append(s.points)
        part.append(np.full(int(k), i, np.int64))
        face.append(s.face_index)
    return PartSamples(np.concatenate(pts), np.concatenate(part), np.concatenate(face))


def box_local(points: np.ndarray, part: np.ndarray, centers: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """points: (N, 3), part: (N,) int -> (N, 3) float64 ``(x - c_part) / h_part``."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    part = np.asarray(part, np.int64)
    return (points - centers[part]) / half_extents[part]


def deform_local(local: np.ndarray, part: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Deform box-local coordinates: local (N, 3), part (N,), params (P, 6) -> (N, 3) ``c' + h' * u``.

    ``params`` may carry leading batch dimensions ((..., P, 6) -> (..., N, 3)).
    """
    params = np.asarray(params)
    return params[..., part, :3] + params[..., part, 3:] * local


def vertex_local_coords(source: CADSource) -> List[np.ndarray]:
    """Box-local coordinates of every vertex: one (V_p, 3) float64 array per part."""
    return [
        (m.vertices - source.box_centers[i]) / source.box_half_extents[i] for i, m in enumerate(source.parts)
    ]


def deformed_parts(source: CADSource, params: np.ndarray) -> List[PartMesh]:
    """The source's part meshes deformed by ``params`` ((P, 6) ``(c, h)`` per part)."""
    params = np.asarray(params, np.float64)
    if params.shape != (source.n_parts, 6):
        raise ValueError(f"params must have shape ({source.n_parts}, 6), got {params.shape}")
    return [
        PartMesh(params[i, :3] + params[i, 3:] * u, m.faces, m.name, m.label)
        for i, (m, u) in enumerate(zip(source.parts, vertex_local_coords(source)))
    ]
