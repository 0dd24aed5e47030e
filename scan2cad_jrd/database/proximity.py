"""Point-to-surface proximity between the parts of one model (Open3D ray-casting scenes).

Every part gets a set of *probe points* (area-weighted surface samples plus its vertices) and an
Open3D :class:`RaycastingScene` holding its triangles. The exact point-to-triangle distance from
another part's probes to a part's surface then gives part-to-part distances (for merging small
components, the far-part policy) and the near-contact regions (for the contact graph), without the
sampling-spacing error a point-to-point search would add.
"""
from __future__ import annotations

from typing import List, NamedTuple, Sequence

import numpy as np
import trimesh

from scan2cad_jrd.database.geometry import allocate_samples, part_areas
from scan2cad_jrd.deps import open3d
from scan2cad_jrd.structures.cad_source import PartMesh


class Probes(NamedTuple):
    """Probe points of a model's parts.

    points : (N, 3) float64; owner : (N,) int64 part index of each probe.
    """

    points: np.ndarray
    owner: np.ndarray


class NearPairs(NamedTuple):
    """Probes that lie within a distance of another part's surface.

    probe : (K,) int64 index into the probes; other : (K,) int64 the part they are near;
    closest : (K, 3) float64 closest point on ``other``; distance : (K,) float64.
    """

    probe: np.ndarray
    other: np.ndarray
    closest: np.ndarray
    distance: np.ndarray


def make_probes(
    parts: Sequence[PartMesh], *, n_samples: int = 1024, min_per_part: int = 32, max_vertices: int = 512, seed: int = 0
) -> Probes:
    """Probe points of every part: area-weighted samples (``n_samples`` in all, at least
    ``min_per_part`` each) plus up to ``max_vertices`` of the part's vertices (a random subset when
    it has more). Parts touch at corners and edges as often as across faces, so the vertices matter.
    """
    rng = np.random.default_rng(seed)
    counts = allocate_samples(part_areas(parts), max(n_samples, min_per_part * len(parts)), min_per_part)
    pts: List[np.ndarray] = []
    own: List[np.ndarray] = []
    for i, (m, k) in enumerate(zip(parts, counts)):
        tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
        s, _ = trimesh.sample.sample_surface(tm, int(k), seed=rng)
        v = m.vertices
        if len(v) > max_vertices:
            v = v[np.sort(rng.choice(len(v), max_vertices, replace=False))]
        p = np.concatenate([np.asarray(s, np.float64), v])
        pts.append(p)
        own.append(np.full(len(p), i, np.int64))
    return Probes(np.concatenate(pts), np.concatenate(own))


def _closest(scene_parts: Sequence[PartMesh], query: np.ndarray):
    """Yield ``(part index, closest points (Q, 3) float64)`` of ``query`` on each part's surface."""
    o3d = open3d()
    q = o3d.core.Tensor(np.ascontiguousarray(query, np.float32))
    for i, m in enumerate(scene_parts):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(m.vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(m.faces, np.uint32)),
        )
        yield i, scene.compute_closest_points(q)["points"].numpy().astype(np.float64)


def part_distance_matrix(parts: Sequence[PartMesh], probes: Probes) -> np.ndarray:
    """(P, P) float64 symmetric matrix of surface-to-surface distances (0 on the diagonal).

    ``D[a, b]`` is the smallest distance from a probe of ``a`` to the surface of ``b`` (and of ``b``
    to ``a``, whichever is smaller).
    """
    p = len(parts)
    d = np.zeros((p, p))
    if p < 2:
        return d
    for b, closest in _closest(parts, probes.points):
        dist = np.linalg.norm(probes.points - closest, axis=1)
        col = np.full(p, np.inf)
        np.minimum.at(col, probes.owner, dist)
        d[:, b] = col
    d = np.minimum(d, d.T)
    np.fill_diagonal(d, 0.0)
    return d


def near_pairs(parts: Sequence[PartMesh], probes: Probes, candidates: np.ndarray, radius: float) -> NearPairs:
    """Probes of part ``a`` within ``radius`` of the surface of part ``b`` for every candidate pair.

    candidates : (C, 2) int64 unordered part pairs to test (both directions are searched).
    Only the probes inside ``b``'s bounding box grown by ``radius`` are queried against ``b``.
    """
    o3d = open3d()
    if len(candidates) == 0:
        z = np.zeros(0, np.int64)
        return NearPairs(z, z, np.zeros((0, 3)), np.zeros(0))
    p = len(parts)
    partner = np.zeros((p, p), bool)
    partner[candidates[:, 0], candidates[:, 1]] = True
    partner[candidates[:, 1], candidates[:, 0]] = True
    out_probe, out_other, out_closest, out_dist = [], [], [], []
    for b in np.flatnonzero(partner.any(axis=0)):
        m = parts[b]
        lo, hi = m.vertices.min(0) - radius, m.vertices.max(0) + radius
        sel = partner[probes.owner, b] & np.all((probes.points >= lo) & (probes.points <= hi), axis=1)
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            continue
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(m.vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(m.faces, np.uint32)),
        )
        q = probes.points[idx]
        closest = scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))["points"].numpy()
        closest = closest.astype(np.float64)
        dist = np.linalg.norm(q - closest, axis=1)
        keep = dist <= radius
        out_probe.append(idx[keep])
        out_other.append(np.full(int(keep.sum()), b, np.int64))
        out_closest.append(closest[keep])
        out_dist.append(dist[keep])
    if not out_probe:
        z = np.zeros(0, np.int64)
        return NearPairs(z, z, np.zeros((0, 3)), np.zeros(0))
    return NearPairs(
        np.concatenate(out_probe), np.concatenate(out_other), np.concatenate(out_closest), np.concatenate(out_dist)
    )


def boxes_within(lo: np.ndarray, hi: np.ndarray, gap: float) -> np.ndarray:
    """(C, 2) int64 pairs ``i < j`` whose axis-aligned boxes ``[lo, hi]`` ((P, 3) each) come within ``gap``."""
    sep = np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])  # (P, P, 3) per-axis gap
    close = np.all(sep <= gap, axis=2)
    i, j = np.nonzero(np.triu(close, k=1))
    return np.stack([i, j], axis=1).astype(np.int64)


def box_gaps(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P, P) float64 Euclidean distance between boxes ``[lo, hi]`` ((P, 3) each); 0 where they overlap."""
    sep = np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])
    return np.linalg.norm(np.clip(sep, 0.0, None), axis=2)
