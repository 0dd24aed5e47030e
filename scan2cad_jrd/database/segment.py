"""Automatic part segmentation of single meshes and merging of parts.

A single-mesh model (ShapeNet's ``model_normalized.obj``, Poly Haven GLBs) is split into its
connected components after welding coincident vertices (UV and normal seams duplicate them);
components that are small both in surface area and in box volume are merged into their nearest
neighbour, smallest first (the ComplementMe heuristic, Sung et al. 2017). The same greedy merge caps
the part count of any model.

It scales with the number of components: the split is one sort of all faces by component, the merge
keeps per-group neighbour lists of the pairs within a small search radius (measured locally, see
:mod:`.proximity`) and a heap of group areas instead of a dense distance matrix, and a group with no
neighbour that close is measured against all others exactly when it merges. The merge order and the
tie-breaking are those of the dense greedy merge, so the result does not depend on the radius.
"""
from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass
from functools import partial
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from scan2cad_jrd.database.geometry import part_areas
from scan2cad_jrd.database.components import component_labels
from scan2cad_jrd.database.proximity import (
    PartDistances,
    make_probes,
    near_part_distances,
    nearest_other_part,
    part_bounds,
)
from scan2cad_jrd.structures.cad_source import PartMesh

log = logging.getLogger(__name__)

# Neighbour search radius of the merge, a fraction of the model diagonal. It only sets how much is
# measured up front: a group with no neighbour that close is measured against everything else
# exactly (proximity.nearest_other_part), so the merge does not depend on it (but for exact ties).
MERGE_SEARCH_RADIUS = 0.002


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


def submesh(part: PartMesh, face_mask: np.ndarray, name: str) -> PartMesh:
    """The faces of ``part`` where ``face_mask`` ((F,) bool) holds, with only the vertices they use."""
    faces = part.faces[face_mask]
    used, inv = np.unique(faces.reshape(-1), return_inverse=True)
    return PartMesh(part.vertices[used], inv.reshape(-1, 3), name, part.label)


def split_by_label(part: PartMesh, labels: np.ndarray, names: Sequence[str]) -> List[PartMesh]:
    """One part per label ``0 .. len(names) - 1`` of ``labels`` ((F,) int64 per face): its faces in
    their original order, with only the vertices they use (ascending), as :func:`submesh` would give.

    One sort of all faces by label instead of a mask per label, so the cost does not grow with the
    number of labels times the number of faces.
    """
    labels = np.asarray(labels, np.int64)
    n = len(names)
    order = np.argsort(labels, kind="stable")
    faces = part.faces[order]
    lab = labels[order]
    key = lab[:, None] * len(part.vertices) + faces  # (F, 3) unique per (label, vertex)
    uniq, inv = np.unique(key.reshape(-1), return_inverse=True)
    vert_lab = uniq // len(part.vertices)
    vert_start = np.searchsorted(vert_lab, np.arange(n + 1))
    local = (inv.reshape(-1) - vert_start[np.repeat(lab, 3)]).reshape(-1, 3)
    face_start = np.searchsorted(lab, np.arange(n + 1))
    verts = part.vertices[uniq % len(part.vertices)]
    return [
        PartMesh(verts[vert_start[k]:vert_start[k + 1]], local[face_start[k]:face_start[k + 1]], names[k], part.label)
        for k in range(n)
    ]


def split_components(part: PartMesh, *, weld_tolerance: float = 1e-6) -> List[PartMesh]:
    """Split ``part`` into connected components, largest area first, named ``<name>_<k>``."""
    v = part.vertices
    diag = float(np.linalg.norm(v.max(0) - v.min(0))) if len(v) else 0.0
    labels = component_labels(v, part.faces, weld_distance=max(diag * weld_tolerance, 1e-12))
    n = int(labels.max()) + 1 if len(labels) else 0
    if n <= 1:
        return [part]
    return split_by_label(part, labels, [f"{part.name}_{k}" for k in range(n)])


Distances = Union[np.ndarray, PartDistances]
Nearest = Callable[[np.ndarray], Tuple[int, float]]


def _neighbours(distances: Distances, p: int) -> List[Dict[int, float]]:
    """Per part, ``{other part: distance}`` of the known (finite, off-diagonal) distances."""
    if isinstance(distances, PartDistances):
        pairs, dist = np.asarray(distances.pairs, np.int64).reshape(-1, 2), np.asarray(distances.distance, np.float64)
    else:
        d = np.asarray(distances, np.float64)
        if d.shape != (p, p):
            raise ValueError(f"distances must have shape ({p}, {p}), got {d.shape}")
        i, j = np.nonzero(np.isfinite(d) & ~np.eye(p, dtype=bool))
        keep = i < j
        pairs = np.stack([i[keep], j[keep]], axis=1)
        dist = np.minimum(d[i[keep], j[keep]], d[j[keep], i[keep]])
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= p or np.any(pairs[:, 0] == pairs[:, 1])):
        raise ValueError(f"distance pairs must be two different parts in [0, {p})")
    nbr: List[Dict[int, float]] = [dict() for _ in range(p)]
    for (a, b), x in zip(pairs.tolist(), dist.tolist()):
        x = min(x, nbr[a].get(b, np.inf))
        nbr[a][b] = x
        nbr[b][a] = x
    return nbr


def _roots(parent: np.ndarray) -> np.ndarray:
    """(P,) the root of every node of the forest ``parent`` (pointer jumping)."""
    owner = parent.copy()
    while True:
        nxt = owner[owner]
        if np.array_equal(nxt, owner):
            return owner
        owner = nxt


def merge_plan(
    areas: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    distances: Distances,
    *,
    min_area: float = 0.0,
    min_volume: float = 0.0,
    max_parts: Optional[int] = None,
    nearest: Optional[Nearest] = None,
) -> np.ndarray:
    """Greedy merge of parts into their nearest neighbours; returns (P,) int64 group per part.

    areas : (P,) surface areas; lo, hi : (P, 3) part boxes; distances : (P, P) surface distances
    (``inf`` where unknown) or the :class:`PartDistances` of the pairs within a search radius.
    While some group has area < ``min_area`` and box volume < ``min_volume``, the smallest such
    group (by area) joins its nearest group; then, while more than ``max_parts`` groups remain, the
    smallest group joins its nearest. A merged group's distance to another is the smaller of its
    members' (single linkage). Groups are numbered by their first part. Ties go to the lower index.

    A group none of whose distances is known is given to ``nearest`` ((P,) bool of its parts ->
    (closest part outside, distance)); ValueError when that is needed and ``nearest`` is None.
    Each merge costs the degree of the two groups in the known-distance graph (plus a heap step).
    """
    p = len(areas)
    area = np.asarray(areas, np.float64).copy()
    glo, ghi = np.array(lo, np.float64), np.array(hi, np.float64)
    if glo.shape != (p, 3) or ghi.shape != (p, 3):
        raise ValueError(f"lo and hi must have shape ({p}, 3), got {glo.shape} and {ghi.shape}")
    nbr = _neighbours(distances, p)
    alive = np.ones(p, bool)
    parent = np.arange(p)
    n_alive = p

    def is_small(g: int) -> bool:
        return bool(area[g] < min_area and np.prod(ghi[g] - glo[g]) < min_volume)

    def target_of(g: int) -> int:
        if nbr[g]:
            return min(nbr[g].items(), key=lambda kv: (kv[1], kv[0]))[0]
        if nearest is None:
            raise ValueError(f"part group {g} has no known distance to any other group and no nearest() was given")
        owner = _roots(parent)
        part, _ = nearest(owner == g)
        return int(owner[part])

    def merge(v: int, t: int) -> None:
        area[t] += area[v]
        glo[t] = np.minimum(glo[t], glo[v])
        ghi[t] = np.maximum(ghi[t], ghi[v])
        nt = nbr[t]
        nt.pop(v, None)
        for k, d in nbr[v].items():
            if k == t:
                continue
            del nbr[k][v]
            x = min(nt.get(k, np.inf), d)
            nt[k] = x
            nbr[k][t] = x
        nbr[v] = {}
        alive[v] = False
        parent[v] = t

    heap = [(float(area[g]), g) for g in range(p)]
    heapq.heapify(heap)
    while heap and n_alive > 1:  # small groups, smallest first (a group never becomes small again)
        a, v = heapq.heappop(heap)
        if not alive[v] or a != area[v] or not is_small(v):
            continue
        t = target_of(v)
        merge(v, t)
        n_alive -= 1
        heapq.heappush(heap, (float(area[t]), t))
    if max_parts is not None and n_alive > max_parts:
        heap = [(float(area[g]), int(g)) for g in np.flatnonzero(alive)]
        heapq.heapify(heap)
        while n_alive > max(max_parts, 1):
            a, v = heapq.heappop(heap)
            if not alive[v] or a != area[v]:
                continue
            t = target_of(v)
            merge(v, t)
            n_alive -= 1
            heapq.heappush(heap, (float(area[t]), t))
    owner = _roots(parent)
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
    order = np.argsort(groups, kind="stable")
    bounds = np.searchsorted(groups[order], np.arange(int(groups.max()) + 2))
    out: List[PartMesh] = []
    for g in range(len(bounds) - 1):
        members = order[bounds[g]:bounds[g + 1]]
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
    distances: Optional[Distances] = None,
    search_radius: float = MERGE_SEARCH_RADIUS,
) -> List[PartMesh]:
    """Merge small parts (see :class:`SegmentConfig`) and then the smallest beyond ``max_parts`` into
    their nearest neighbours.

    ``distances`` ((P, P) or :class:`PartDistances`) is measured from probe points when not given:
    exactly for the pairs within ``search_radius`` of the model diagonal, and for a group with no
    neighbour that close, against all other parts when it merges (:func:`proximity.nearest_other_part`).
    """
    if len(parts) <= 1:
        return list(parts)
    areas = part_areas(parts)
    lo, hi = part_bounds(parts)
    nearest: Optional[Nearest] = None
    if distances is None:
        probes = make_probes(parts, n_samples=64 * len(parts), min_per_part=16, seed=seed)
        diag = float(np.linalg.norm(hi.max(0) - lo.min(0)))
        distances = near_part_distances(parts, probes, search_radius * diag)
        nearest = partial(nearest_other_part, parts, probes)
    model_vol = float(np.prod(hi.max(0) - lo.min(0)))
    groups = merge_plan(
        areas, lo, hi, distances,
        min_area=min_area_fraction * areas.sum(), min_volume=min_volume_fraction * model_vol, max_parts=max_parts,
        nearest=nearest,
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
