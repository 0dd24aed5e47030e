"""Objects from the over-segments of a room mesh (:mod:`scan2cad_jrd.frontend.mesh_segments`).

1. **Room segments out.** A segment is floor, wall or ceiling when most of its vertices
   (``support_fraction``) are in the support stage's removal (the floor band, the wall bands, the
   ceiling; mapped by vertex index), so the decision is the support stage's, taken per segment: a
   segment that is mostly object keeps its few vertices inside a removal band (a chair's feet), a
   segment that is mostly wall loses the strip that stood out of the band.
2. **Segment-level merging.** The remaining segments form a graph by mesh adjacency; two
   neighbours merge when their shared boundary is mostly convex (``convex_fraction`` of the triangle
   pairs across it: the faces of one box, a seat and its front) or when one rests on the other (the
   lower one's top within ``rest_tolerance`` of the upper one's bottom and their footprints
   overlap: a table top on its legs, a cushion on a sofa). Longest boundary first.
3. **Region-level merging** (``rounds`` passes over the regions step 2 left; candidates found
   batched per pass, taken longest shared boundary first), for the concave seams *inside* one
   object that step 2 leaves open (seat and back, doors on a cabinet body, a top on its legs):
   * *stacked*: the two XY footprint boxes overlap by ``footprint_overlap`` of the smaller one:
     parts stacked on one footprint are one object (cushions on a seat, a seat on its legs);
   * *attached*: the shared boundary is ``seam_fraction`` of the smaller region's whole boundary:
     a piece mostly enclosed by its neighbour belongs to it (two objects that merely touch share a
     small part of their outline);
   * *small*: a region under ``small_points`` vertices joins its neighbour (longest boundary first):
     too small to be an object on its own at the reconstruction's resolution.
4. **Refusals** (every merge of steps 2 and 3): the union must stay within ``max_size`` (the
   object filter) and ``max_height``; it must not be a wall-like slab (thinner than
   ``slab_thickness`` across and at least ``slab_length`` long or tall: a strip of wall the support
   stage left); and two regions that both touch the floor (bottom below ``floor_contact``) and are
   both object-sized (footprint at least ``object_size`` across in X and Y) only merge when their
   footprints overlap (``footprint_overlap``): two pieces of furniture standing side by side are
   two objects, whatever their contact looks like.
5. **Filters** of the DBSCAN segmentation (:class:`~scan2cad_jrd.frontend.segment.SegmentConfig`):
   ``min_cluster_points`` vertices, largest extent within [``min_size``, ``max_size``], top above
   ``min_top_height``, bottom below ``max_bottom_height``; then **clutter** out: an object smaller
   than ``clutter_size`` that neither touches the floor nor rests on a larger object (its bottom
   within ``rest_tolerance`` of that one's top, footprints touching) is dropped (things on a wall
   shelf, fragments of the reconstruction).

Measured (segmentation alone; benchmarks/results/real_rooms.md and the brief's generated-room
check): on ScanNet scene0000_00 the region rules cut the mesh segmentation's objects from 93 to
43, with 5/22 furniture found at IoU 0.5 (7/22 before; 12/22 with the unannotated vertices
ignored); on 20 generated reconstructed rooms (meshes) 47/59 found in 145 pieces (46/59 in 247
before; DBSCAN 52/59 in 75), so the segmentation of the whole scan stays off by default; the
segment step uses it by default only for the clusters DBSCAN finds too large for one object
(``SegmentStepConfig.oversize_mesh_fallback``).

Vertices in the gravity frame (Z up, floor at 0, metres).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import List, NamedTuple

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.mesh_segments import MeshSegments
from scan2cad_jrd.frontend.segment import SegmentConfig

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeshObjectConfig:
    """Objects from mesh segments (metres; see the module doc for what each rule does and why).

    support_fraction : a segment with at least this fraction of its vertices removed by the support
        stage is floor/wall/ceiling.
    convex_fraction : neighbours merge when at least this fraction of the triangle pairs across
        their boundary are convex folds; > 1 disables.
    min_boundary : ... and their boundary has at least this many triangle pairs (every rule).
    rest_tolerance : a segment rests on a neighbour when its bottom is within this of the
        neighbour's top (or the neighbour's bottom within this of its top); < 0 disables.
    footprint_overlap : stacked rule: neighbours merge when their XY boxes overlap by at least this
        share of the smaller box's area; > 1 disables. Also the overlap below which two
        floor-standing object-sized regions count as side by side.
    seam_fraction : attached rule: neighbours merge when their shared boundary is at least this
        share of the smaller region's whole boundary; > 1 disables.
    small_points : a region with fewer vertices joins the neighbour it shares most boundary with; 0 disables.
    rounds : passes of the region-level rules (stacked, attached, small) after the segment-level ones.
    max_height : no merge makes a region taller than this.
    slab_thickness, slab_length : no merge makes (or grows) a slab: a region thinner than
        ``slab_thickness`` across in XY and at least ``slab_length`` long or tall (a wall strip).
    floor_contact : a region touches the floor when its bottom is below this height.
    object_size : a region is object-sized when its footprint is at least this across in both X and
        Y (one face, a panel or a door is not); two object-sized regions that both touch the floor
        and stand side by side never merge.
    clutter_size : an object smaller than this (largest extent) that neither touches the floor nor
        rests on a larger object is dropped; 0 disables.
    """

    support_fraction: float = 0.5
    convex_fraction: float = 0.4
    min_boundary: int = 3
    rest_tolerance: float = 0.1
    footprint_overlap: float = 0.6
    seam_fraction: float = 0.3
    small_points: int = 100
    rounds: int = 3
    max_height: float = 2.2
    slab_thickness: float = 0.12
    slab_length: float = 1.0
    floor_contact: float = 0.15
    object_size: float = 0.35
    clutter_size: float = 0.25

    def __post_init__(self) -> None:
        if not 0 < self.support_fraction <= 1 or self.convex_fraction <= 0 or self.min_boundary < 1:
            raise InputError(f"need support_fraction in (0, 1], convex_fraction > 0, min_boundary >= 1; got "
                             f"{self.support_fraction}, {self.convex_fraction}, {self.min_boundary}")
        if (self.footprint_overlap <= 0 or self.seam_fraction <= 0 or self.small_points < 0 or self.rounds < 0
                or self.max_height <= 0 or self.slab_thickness < 0 or self.slab_length <= 0
                or self.object_size <= 0 or self.clutter_size < 0):
            raise InputError(f"MeshObjectConfig out of range: {self}")


class MeshObjects(NamedTuple):
    """instances : per object, (K_i,) int64 ascending vertex indices (only vertices not removed);
    segment_object : (S,) int64 object per segment (-1: room segment or filtered out);
    room_segments : (S,) bool the segments taken as floor/wall/ceiling; n_merged : merges made."""

    instances: List[np.ndarray]
    segment_object: np.ndarray
    room_segments: np.ndarray
    n_merged: int


def _boxes(vertices: np.ndarray, labels: np.ndarray, n: int) -> tuple:
    """Per label 0..n-1 the (n, 3) lower and upper box corners of its vertices (+-inf when empty)."""
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    ok = labels >= 0
    np.minimum.at(lo, labels[ok], vertices[ok])
    np.maximum.at(hi, labels[ok], vertices[ok])
    return lo, hi


def footprint_overlap(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """(E,) share of the smaller XY box covered by the other, for (E, 3) box corners of a and b
    (each box widened to at least 1 cm across, so a thin leg inside a top's footprint is covered)."""
    def widen(lo, hi):
        c = (lo[:, :2] + hi[:, :2]) / 2
        return np.minimum(lo[:, :2], c - 0.005), np.maximum(hi[:, :2], c + 0.005)

    with np.errstate(invalid="ignore"):  # empty boxes (+-inf) give NaN: no overlap
        la, ha = widen(lo_a, hi_a)
        lb, hb = widen(lo_b, hi_b)
        inter = np.prod(np.clip(np.minimum(ha, hb) - np.maximum(la, lb), 0.0, None), axis=1)
        smaller = np.minimum(np.prod(ha - la, axis=1), np.prod(hb - lb, axis=1))
        return np.nan_to_num(inter / smaller, nan=0.0)


class _Regions:
    """Union-find over segments with each root's box and vertex count, and the merge refusals."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, count: np.ndarray, config: MeshObjectConfig,
                 limits: SegmentConfig) -> None:
        self.par = list(range(len(count)))
        self.lo, self.hi, self.count = lo.copy(), hi.copy(), count.astype(np.int64).copy()
        self.config, self.limits = config, limits
        self.n_merged = 0

    def find(self, x: int) -> int:
        par = self.par
        while par[x] != x:
            par[x] = par[par[x]]
            x = par[x]
        return x

    def _slab(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        ext = hi - lo
        c = self.config
        return float(ext[:2].min()) < c.slab_thickness and float(max(ext[:2].max(), ext[2])) >= c.slab_length

    def _standing_object(self, r: int) -> bool:
        c = self.config
        return bool(self.lo[r, 2] <= c.floor_contact and float(np.min(self.hi[r, :2] - self.lo[r, :2])) >= c.object_size)

    def union(self, i: int, j: int) -> bool:
        """Merge the regions of segments i and j unless the result breaks a limit (module doc, 3)."""
        ri, rj = self.find(i), self.find(j)
        if ri == rj:
            return False
        ulo, uhi = np.minimum(self.lo[ri], self.lo[rj]), np.maximum(self.hi[ri], self.hi[rj])
        ext = uhi - ulo
        c = self.config
        if float(ext.max()) > self.limits.max_size or float(ext[2]) > c.max_height or self._slab(ulo, uhi):
            return False
        if self._standing_object(ri) and self._standing_object(rj):
            cover = footprint_overlap(self.lo[[ri]], self.hi[[ri]], self.lo[[rj]], self.hi[[rj]])[0]
            if cover < c.footprint_overlap:
                return False  # two floor-standing objects side by side
        if self.count[rj] > self.count[ri]:
            ri, rj = rj, ri
        self.par[rj] = ri
        self.lo[ri], self.hi[ri] = ulo, uhi
        self.count[ri] += self.count[rj]
        self.n_merged += 1
        return True

    def roots(self) -> np.ndarray:
        return np.array([self.find(x) for x in range(len(self.par))], np.int64)


def _region_pairs(fl: np.ndarray, pairs: np.ndarray, root: np.ndarray, room: np.ndarray) -> tuple:
    """Adjacent non-room regions (E, 2) (sorted, unique), their shared boundary (E,) in triangle
    pairs, and every region's whole boundary (S,) (triangle pairs to any other segment, room included)."""
    a, b = root[fl[pairs[:, 0]]], root[fl[pairs[:, 1]]]
    diff = a != b
    perimeter = np.bincount(a[diff], minlength=len(root)) + np.bincount(b[diff], minlength=len(root))
    cross = diff & ~room[a] & ~room[b]
    if not cross.any():
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64), perimeter
    key, inverse = np.unique(np.stack([np.minimum(a[cross], b[cross]), np.maximum(a[cross], b[cross])], 1), axis=0,
                             return_inverse=True)
    return key, np.bincount(inverse.reshape(-1), minlength=len(key)), perimeter


def _region_round(reg: _Regions, fl: np.ndarray, pairs: np.ndarray, room: np.ndarray) -> int:
    """One pass of the region-level rules (stacked, attached, small; module doc, 2): candidates
    batched, then taken greedily, longest shared boundary first. Returns the merges made."""
    c = reg.config
    root = reg.roots()
    key, shared, perimeter = _region_pairs(fl, pairs, root, room)
    if not len(key):
        return 0
    i, j = key[:, 0], key[:, 1]
    ok = shared >= c.min_boundary
    stacked = footprint_overlap(reg.lo[i], reg.hi[i], reg.lo[j], reg.hi[j]) >= c.footprint_overlap
    attached = shared >= c.seam_fraction * np.minimum(perimeter[i], perimeter[j])
    small = np.minimum(reg.count[i], reg.count[j]) < c.small_points
    cand = ok & (stacked | attached | small)
    before = reg.n_merged
    for x, y in key[cand][np.argsort(-shared[cand], kind="stable")].tolist():
        reg.union(x, y)
    return reg.n_merged - before


def _clutter(lo: np.ndarray, hi: np.ndarray, config: MeshObjectConfig) -> np.ndarray:
    """(K,) bool per object box (K, 3): small, off the floor and on no larger object (module doc, 4)."""
    ext = (hi - lo).max(axis=1)
    small = ext < config.clutter_size
    off_floor = lo[:, 2] > config.floor_contact
    k = len(lo)
    if not k:
        return np.zeros(0, bool)
    # resting on object b: bottom within rest_tolerance of b's top, footprints touching, b larger
    tol = max(config.rest_tolerance, 0.0)
    near = np.abs(lo[:, None, 2] - hi[None, :, 2]) <= tol
    touch = np.all((np.minimum(hi[:, None, :2], hi[None, :, :2]) >= np.maximum(lo[:, None, :2], lo[None, :, :2])), axis=2)
    larger = ext[None, :] > ext[:, None]
    rests = np.any(near & touch & larger, axis=1)
    return small & off_floor & ~rests


def segment_objects(vertices: np.ndarray, segments: MeshSegments, removed: np.ndarray,
                    config: MeshObjectConfig = MeshObjectConfig(), limits: SegmentConfig = SegmentConfig()) -> MeshObjects:
    """Objects of a room mesh from its over-segmentation (see the module doc).

    vertices : (V, 3) gravity frame; segments : :func:`~scan2cad_jrd.frontend.mesh_segments.over_segment`
    of the mesh; removed : (V,) bool, the vertices the earlier stages removed (support, denoising);
    limits : the object filters (``min_cluster_points``, ``min_size``, ``max_size``,
    ``min_top_height``, ``max_bottom_height``).
    """
    v = np.asarray(vertices, np.float64)
    removed = np.asarray(removed, bool)
    lab = segments.vertex_labels
    if v.shape != (len(lab), 3) or removed.shape != (len(lab),):
        raise InputError(f"need vertices (V, 3) and removed (V,) for V = {len(lab)}, got {v.shape}, {removed.shape}")
    s = segments.n_segments
    ok = lab >= 0
    count = np.bincount(lab[ok], minlength=s)
    gone = np.bincount(lab[ok], weights=removed[ok], minlength=s)
    room = gone >= config.support_fraction * np.maximum(count, 1)
    # 1. Segment adjacency across the dual edges, with the share of convex folds.
    fl = segments.face_labels
    a, b = fl[segments.pairs[:, 0]], fl[segments.pairs[:, 1]]
    cross = (a != b) & ~room[a] & ~room[b]
    lo_ab, hi_ab = np.minimum(a[cross], b[cross]), np.maximum(a[cross], b[cross])
    key, inverse = np.unique(np.stack([lo_ab, hi_ab], 1), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n_pairs = np.bincount(inverse, minlength=len(key))
    n_convex = np.bincount(inverse, weights=segments.convex[cross], minlength=len(key))
    keep_v = ok & ~removed & ~room[np.maximum(lab, 0)]
    lo, hi = _boxes(v, np.where(keep_v, lab, -1), s)
    kept_count = np.bincount(lab[keep_v], minlength=s)
    strong = n_pairs >= config.min_boundary
    convex = strong & (n_convex >= config.convex_fraction * n_pairs)
    rests = np.zeros(len(key), bool)
    if config.rest_tolerance >= 0 and len(key):
        i, j = key[:, 0], key[:, 1]
        on = (np.abs(lo[i, 2] - hi[j, 2]) <= config.rest_tolerance) | (np.abs(lo[j, 2] - hi[i, 2]) <= config.rest_tolerance)
        overlap = np.all(np.minimum(hi[i, :2], hi[j, :2]) >= np.maximum(lo[i, :2], lo[j, :2]), axis=1)
        rests = on & overlap  # any shared edge: a thin leg meets the top along a few
    merge = convex | rests
    # Greedy union by boundary length, each union checked against the limits.
    reg = _Regions(lo, hi, kept_count, config, limits)
    for i, j in key[merge][np.argsort(-n_pairs[merge], kind="stable")].tolist():
        reg.union(i, j)
    # 2. Region-level rules, a few rounds (each round's merges change the boxes and boundaries).
    for _ in range(config.rounds):
        if not _region_round(reg, fl, segments.pairs, room):
            break
    root = reg.roots()
    # 3. Objects: kept vertices of the non-room segments, by root, then filtered.
    obj_of_vertex = np.where(keep_v, root[np.maximum(lab, 0)], -1)
    idx = np.flatnonzero(obj_of_vertex >= 0)
    groups: List[np.ndarray] = []
    if len(idx):
        order_v = idx[np.argsort(obj_of_vertex[idx], kind="stable")]
        cuts = np.flatnonzero(np.diff(obj_of_vertex[order_v])) + 1
        for group in np.split(order_v, cuts):
            p = v[group]
            ext = float(np.ptp(p, axis=0).max())
            if len(group) < limits.min_cluster_points or not limits.min_size <= ext <= limits.max_size:
                continue
            if p[:, 2].max() < limits.min_top_height:
                continue
            if limits.max_bottom_height is not None and p[:, 2].min() > limits.max_bottom_height:
                continue
            groups.append(group)
    # 4. Clutter out.
    if groups and config.clutter_size > 0:
        blo = np.array([v[g].min(axis=0) for g in groups])
        bhi = np.array([v[g].max(axis=0) for g in groups])
        drop = _clutter(blo, bhi, config)
        groups = [g for g, d in zip(groups, drop) if not d]
    instances: List[np.ndarray] = []
    segment_object = np.full(s, -1, np.int64)
    for group in groups:
        segment_object[root == obj_of_vertex[group[0]]] = len(instances)
        instances.append(np.sort(group))
    segment_object[room] = -1
    logger.debug("mesh objects: %d segments, %d room, %d merges, %d objects", s, int(room.sum()), reg.n_merged,
                 len(instances))
    return MeshObjects(instances, segment_object, room, reg.n_merged)


__all__ = ["MeshObjectConfig", "MeshObjects", "footprint_overlap", "segment_objects"]
