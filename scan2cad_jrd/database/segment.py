"""Automatic part segmentation of single meshes and merging of parts.

A single-mesh model (ShapeNet's ``model_normalized.obj``, Poly Haven GLBs) is split into its
connected components after welding coincident vertices (UV and normal seams duplicate them);
components that are small both in surface area and in box volume are merged into their nearest
neighbour, smallest first (the ComplementMe heuristic, Sung et al. 2017). The same greedy merge caps
the part count of any model.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np
import trimesh

from scan2cad_jrd.database.geometry import part_areas
from scan2cad_jrd.database.proximity import make_probes, part_distance_matrix
from scan2cad_jrd.structures.cad_source import PartMesh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SegmentConfig:
    """weld_tolerance : vertices closer than this fraction of the mesh diagonal are one vertex;
    min_area_fraction, min_volume_fraction : a component is small when its area is below this
    fraction of the total surface area AND its box volume below this fraction of the model's box
    volume (1.0 for either makes that test always pass)."""

    weld_tolerance: float = 1e-6
    min_area_fraction: float = 0.01
    min_volume_fraction: float = 0.01

    def __post_init__(self) -> None:
        if not self.weld_tolerance > 0:
            raise ValueError(f"weld_tolerance must be > 0, got {self.weld_tolerance}")
        for k in ("min_area_fraction", "min_volume_fraction"):
            v = getattr(self, k)
            if not 0 <= v <= 1:
                raise ValueError(f"{k} must be in [0, 1], got {v}")


def component_labels(vertices: np.ndarray, faces: np.ndarray, *, weld_distance: float) -> np.ndarray:
    """(F,) int64 connected-component label of each face (edge adjacency after welding vertices on
    a grid of ``weld_distance``); labels are ordered by decreasing component area."""
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    keys = np.round(np.asarray(vertices, np.float64) / weld_distance).astype(np.int64)
    _, weld = np.unique(keys, axis=0, return_inverse=True)
    welded = weld.reshape(-1)[faces]
    adjacency = trimesh.graph.face_adjacency(faces=welded)
    labels = trimesh.graph.connected_component_labels(adjacency, node_count=len(faces)).astype(np.int64)
    tri = np.asarray(vertices, np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    comp_area = np.bincount(labels, weights=area)
    order = np.lexsort((np.arange(len(comp_area)), -comp_area))  # largest first, ties by label
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels]


def submesh(part: PartMesh, face_mask: np.ndarray, name: str) -> PartMesh:
    """The faces of ``part`` where ``face_mask`` ((F,) bool) holds, with only the vertices they use."""
    faces = part.faces[face_mask]
    used, inv = np.unique(faces.reshape(-1), return_inverse=True)
    return PartMesh(part.vertices[used], inv.reshape(-1, 3), name, part.label)


def split_components(part: PartMesh, *, weld_tolerance: float = 1e-6) -> List[PartMesh]:
    """Split ``part`` into connected components, largest area first, named ``<name>_<k>``."""
    v = part.vertices
    diag = float(np.linalg.norm(v.max(0) - v.min(0))) if len(v) else 0.0
    labels = component_labels(v, part.faces, weld_distance=max(diag * weld_tolerance, 1e-12))
    n = int(labels.max()) + 1 if len(labels) else 0
    if n <= 1:
        return [part]
    return [submesh(part, labels == k, f"{part.name}_{k}") for k in range(n)]


def merge_plan(
    areas: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    distances: np.ndarray,
    *,
    min_area: float = 0.0,
    min_volume: float = 0.0,
    max_parts: Optional[int] = None,
) -> np.ndarray:
    """Greedy merge of parts into their nearest neighbours; returns (P,) int64 group per part.

    areas : (P,) surface areas; lo, hi : (P, 3) part boxes; distances : (P, P) surface distances.
    While some group has area < ``min_area`` and box volume < ``min_volume``, the smallest such
    group (by area) joins its nearest group; then, while more than ``max_parts`` groups remain, the
    smallest group joins its nearest. Groups are numbered by their first part.
    """
    p = len(areas)
    area = np.asarray(areas, np.float64).copy()
    glo, ghi = np.array(lo, np.float64), np.array(hi, np.float64)
    dist = np.array(distances, np.float64)
    if dist.shape != (p, p):
        raise ValueError(f"distances must have shape ({p}, {p}), got {dist.shape}")
    np.fill_diagonal(dist, np.inf)
    alive = np.ones(p, bool)
    owner = np.arange(p)
    # At most P - 1 merges; each step is a few O(P) array operations.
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


def merge_part_meshes(parts: Sequence[PartMesh], groups: np.ndarray) -> List[PartMesh]:
    """Concatenate the parts of each group (``groups``: (P,) int64 from :func:`merge_plan`).

    A merged part keeps the name and label of its largest-area member.
    """
    groups = np.asarray(groups, np.int64)
    areas = part_areas(parts)
    out: List[PartMesh] = []
    for g in range(int(groups.max()) + 1):
        members = np.flatnonzero(groups == g)
        if len(members) == 1:
            out.append(parts[members[0]])
            continue
        lead = parts[members[np.argmax(areas[members])]]
        offs = np.cumsum([0] + [len(parts[i].vertices) for i in members[:-1]])
        verts = np.concatenate([parts[i].vertices for i in members])
        faces = np.concatenate([parts[i].faces + o for i, o in zip(members, offs)])
        out.append(PartMesh(verts, faces, lead.name, lead.label))
    return out


def merge_small_and_excess(
    parts: Sequence[PartMesh],
    *,
    min_area_fraction: float,
    min_volume_fraction: float,
    max_parts: Optional[int],
    seed: int = 0,
    distances: Optional[np.ndarray] = None,
) -> List[PartMesh]:
    """Merge small parts (see :class:`SegmentConfig`) and then the smallest beyond ``max_parts`` into
    their nearest neighbours. ``distances`` ((P, P)) is computed from probe points when not given."""
    if len(parts) <= 1:
        return list(parts)
    areas = part_areas(parts)
    lo = np.stack([m.vertices.min(0) for m in parts])
    hi = np.stack([m.vertices.max(0) for m in parts])
    if distances is None:
        distances = part_distance_matrix(parts, make_probes(parts, n_samples=64 * len(parts), min_per_part=16, seed=seed))
    model_vol = float(np.prod(hi.max(0) - lo.min(0)))
    groups = merge_plan(
        areas, lo, hi, distances,
        min_area=min_area_fraction * areas.sum(), min_volume=min_volume_fraction * model_vol, max_parts=max_parts,
    )
    if groups.max() + 1 == len(parts):
        return list(parts)
    return merge_part_meshes(parts, groups)


def segment_mesh(part: PartMesh, config: SegmentConfig = SegmentConfig(), *, seed: int = 0) -> List[PartMesh]:
    """Connected components of ``part`` with the small ones merged into their nearest neighbours."""
    comps = split_components(part, weld_tolerance=config.weld_tolerance)
    if len(comps) == 1:
        return comps
    merged = merge_small_and_excess(
        comps, min_area_fraction=config.min_area_fraction, min_volume_fraction=config.min_volume_fraction,
        max_parts=None, seed=seed,
    )
    log.debug("segmented %r: %d components -> %d parts", part.name, len(comps), len(merged))
    return merged
