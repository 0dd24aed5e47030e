"""Slow, simple references of the database's proximity and merge code (the implementations the
fast ones replaced), kept here only to check the fast ones against.

* every part gets its own ray-casting scene and is measured against *all* probes;
* contacts prefilter part pairs with a dense (P, P, 3) box test;
* the greedy merge keeps a dense (P, P) distance matrix and rescans every group each step.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import open3d as o3d

from scan2cad_jrd.database.proximity import NearPairs, Probes
from scan2cad_jrd.structures import PartMesh


def _scene(m: PartMesh):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(m.vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(m.faces, np.uint32)))
    return scene


def closest_on(m: PartMesh, query: np.ndarray) -> np.ndarray:
    """(Q, 3) float64 closest points of ``query`` on the surface of ``m``."""
    q = o3d.core.Tensor(np.ascontiguousarray(query, np.float32))
    return _scene(m).compute_closest_points(q)["points"].numpy().astype(np.float64)


def distance_matrix(parts: Sequence[PartMesh], probes: Probes) -> np.ndarray:
    """(P, P): one scene per part, every probe measured against every part."""
    p = len(parts)
    d = np.zeros((p, p))
    for b, m in enumerate(parts):
        dist = np.linalg.norm(probes.points - closest_on(m, probes.points), axis=1)
        col = np.full(p, np.inf)
        np.minimum.at(col, probes.owner, dist)
        d[:, b] = col
    d = np.minimum(d, d.T)
    np.fill_diagonal(d, 0.0)
    return d


def near_pairs(parts: Sequence[PartMesh], probes: Probes, radius: float) -> NearPairs:
    """Probes within ``radius`` of another part: box pairs prefiltered densely, then per part the
    partner probes inside its grown box measured against it."""
    lo = np.stack([m.vertices.min(0) for m in parts])
    hi = np.stack([m.vertices.max(0) for m in parts])
    sep = np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])
    partner = np.all(sep <= radius, axis=2)
    np.fill_diagonal(partner, False)
    out = [[], [], [], []]
    for b in np.flatnonzero(partner.any(axis=0)):
        m = parts[b]
        blo, bhi = m.vertices.min(0) - radius, m.vertices.max(0) + radius
        sel = partner[probes.owner, b] & np.all((probes.points >= blo) & (probes.points <= bhi), axis=1)
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            continue
        closest = closest_on(m, probes.points[idx])
        dist = np.linalg.norm(probes.points[idx] - closest, axis=1)
        keep = dist <= radius
        for o, v in zip(out, (idx[keep], np.full(int(keep.sum()), b), closest[keep], dist[keep])):
            o.append(v)
    if not out[0]:
        return NearPairs(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    return NearPairs(*(np.concatenate(o) for o in out))


def merge_plan(areas, lo, hi, distances, *, min_area=0.0, min_volume=0.0, max_parts=None) -> np.ndarray:
    """The dense greedy merge: every step rescans all groups for the smallest small one (or, past
    the small ones, the smallest while more than ``max_parts``) and joins it to its nearest."""
    p = len(areas)
    area = np.asarray(areas, np.float64).copy()
    glo, ghi = np.array(lo, np.float64), np.array(hi, np.float64)
    dist = np.array(distances, np.float64)
    np.fill_diagonal(dist, np.inf)
    alive = np.ones(p, bool)
    owner = np.arange(p)
    for _ in range(p - 1):
        vol = np.prod(ghi - glo, axis=1)
        small = alive & (area < min_area) & (vol < min_volume)
        if small.any():
            cand = small
        elif max_parts is not None and alive.sum() > max_parts:
            cand = alive
        else:
            break
        victim = int(np.flatnonzero(cand)[np.argmin(area[cand])])
        row = np.where(alive, dist[victim], np.inf)
        row[victim] = np.inf
        target = int(np.argmin(row))
        area[target] += area[victim]
        glo[target] = np.minimum(glo[target], glo[victim])
        ghi[target] = np.maximum(ghi[target], ghi[victim])
        merged = np.minimum(dist[target], dist[victim])
        dist[target], dist[:, target] = merged, merged
        dist[target, target] = np.inf
        dist[victim], dist[:, victim] = np.inf, np.inf
        alive[victim] = False
        owner[owner == victim] = target
    _, first = np.unique(owner, return_index=True)
    order = np.argsort(first)
    relabel = np.empty(p, np.int64)
    relabel[np.unique(owner)[order]] = np.arange(len(order))
    return relabel[owner]
