"""Point-to-surface proximity between the parts of one model.

Every part gets a set of *probe points* (area-weighted surface samples plus its vertices). The exact
point-to-triangle distance from one part's probes to another part's surface gives part-to-part
distances (for merging small components, the far-part policy) and the near-contact regions (for the
contact graph), without the sampling-spacing error a point-to-point search would add.

The work is local, and the answers are those of measuring every probe against every part. One
:class:`ProbeIndex` over all probes (sorted along each axis and along a Z-order curve) finds, for all
parts at once, the probes of other parts inside the boxes of each part's connected pieces grown by
the search radius, and only those are measured against the part's surface (an Open3D
``RaycastingScene`` holding just that part's triangles). The cost follows the number of (probe,
nearby part) pairs — about as many are measured as are found near — instead of parts x probes.
Pairs farther apart than the radius are absent from :class:`PartDistances`;
:func:`nearest_other_part` measures a group of parts against everything else exactly, for the rare
merge that needs a farther neighbour.
"""
from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import trimesh

from scan2cad_jrd.database.components import component_boxes
from scan2cad_jrd.database.geometry import allocate_samples, part_areas
from scan2cad_jrd.deps import open3d
from scan2cad_jrd.structures.cad_source import PartMesh

# points_in_boxes tests up to this many (box, point) pairs directly, more through a ProbeIndex.
DENSE_BOX_TESTS = 1 << 19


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
    Ordered by ``other``, then by ``probe``.
    """

    probe: np.ndarray
    other: np.ndarray
    closest: np.ndarray
    distance: np.ndarray


class PartDistances(NamedTuple):
    """Surface distances of the part pairs that come within ``radius``.

    pairs : (K, 2) int64 parts ``i < j`` in lexicographic order; distance : (K,) float64 the smallest
    distance from a probe of either part to the other's surface (exact for every pair whose distance
    is at most ``radius``; pairs farther apart are absent); radius : the search radius.
    """

    pairs: np.ndarray
    distance: np.ndarray
    radius: float


def part_bounds(parts: Sequence[PartMesh]) -> Tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)``, each (P, 3) float64: the axis-aligned box of each part's vertices."""
    return np.stack([m.vertices.min(0) for m in parts]), np.stack([m.vertices.max(0) for m in parts])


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


def _scene(vertices: np.ndarray, faces: np.ndarray):
    """An Open3D ray-casting scene of one triangle mesh (float32 vertices, uint32 faces)."""
    o3d = open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)),
    )
    return scene


def _closest_points(scene, query: np.ndarray):
    """``(closest (Q, 3) float64, primitive id (Q,) int64)`` of ``query`` ((Q, 3)) on ``scene``."""
    o3d = open3d()
    ans = scene.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(query, np.float32)))
    return ans["points"].numpy().astype(np.float64), ans["primitive_ids"].numpy().astype(np.int64)


def _concat(parts: Sequence[PartMesh], members: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and the part of each face of the parts listed in ``members`` as one mesh."""
    offs = np.cumsum([0] + [len(parts[i].vertices) for i in members[:-1]])
    v = np.concatenate([parts[i].vertices for i in members])
    f = np.concatenate([parts[i].faces + o for i, o in zip(members, offs)])
    face_part = np.repeat(members, [len(parts[i].faces) for i in members])
    return v, f, face_part


def _spread_bits(q: np.ndarray) -> np.ndarray:
    """The low 21 bits of ``q`` (int64) moved to every third bit (the Morton interleave of one axis)."""
    q = q.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        q = (q | (q << np.uint64(shift))) & np.uint64(mask)
    return q


def _morton(points: np.ndarray, origin: np.ndarray, scale: float) -> np.ndarray:
    """(N,) uint64 Morton code of ``points`` ((N, 3)) on the grid ``(p - origin) * scale`` (21 bits
    per axis, clipped): monotone in every coordinate, so a point inside a box has its code between
    the codes of the box's corners."""
    q = np.clip(np.floor((points - origin) * scale), 0, 2**21 - 1).astype(np.int64)
    return _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))


def _grid_scale(points: np.ndarray) -> Tuple[np.ndarray, float]:
    """Origin and scale of the Morton grid over the box of ``points``."""
    span = float(np.max(np.ptp(points, axis=0))) if len(points) else 0.0
    return points.min(0), ((2**21 - 1) / span if span > 0 else 1.0)


class ProbeIndex:
    """Probes sorted along each axis and along a Z-order (Morton) curve over their box.

    A box query takes, of the four, the sorted range that holds the fewest candidates (binary
    searches; a point inside a box has its coordinates, and its Morton code, between the corners')
    and checks the coordinates of those; all boxes are answered together, in batches of at most
    ``batch`` candidates.
    """

    def __init__(self, points: np.ndarray, batch: int = 1 << 20):
        self.origin, self.scale = _grid_scale(points)
        code = _morton(points, self.origin, self.scale)
        self.order = np.stack([np.argsort(points[:, k], kind="stable") for k in range(3)]
                              + [np.argsort(code, kind="stable")])  # (4, N)
        self.sorted_points = points[self.order]  # (4, N, 3)
        self.keys = np.stack([self.sorted_points[k, :, k] for k in range(3)])  # (3, N) float64
        self.codes = code[self.order[3]]  # (N,) uint64
        self.batch = batch

    def ranges(self, lo: np.ndarray, hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For boxes ``[lo, hi]`` ((B, 3) each): the sorted order (B,) (0-2 an axis, 3 the Morton
        curve) whose range holds the fewest candidates, the range's start (B,) and its length (B,),
        an upper bound of the points inside each box."""
        start = [np.searchsorted(self.keys[k], lo[:, k], "left") for k in range(3)]
        stop = [np.searchsorted(self.keys[k], hi[:, k], "right") for k in range(3)]
        start.append(np.searchsorted(self.codes, _morton(lo, self.origin, self.scale), "left"))
        stop.append(np.searchsorted(self.codes, _morton(hi, self.origin, self.scale), "right"))
        start, stop = np.stack(start, 1), np.stack(stop, 1)  # (B, 4)
        rows = np.arange(len(lo))
        which = np.argmin(stop - start, axis=1)
        return which, start[rows, which], np.maximum(stop[rows, which] - start[rows, which], 0)

    def hits(self, lo: np.ndarray, hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """``(box, point)``: (H,) int64 each, every point inside a box ``[lo, hi]`` ((B, 3) each)."""
        which, start, count = self.ranges(lo, hi)
        boxes = np.flatnonzero(count > 0)
        boxes = boxes[np.argsort(which[boxes], kind="stable")]
        # consecutive runs of boxes with at most `batch` candidates (a larger box alone)
        total = np.cumsum(count[boxes])
        cuts = [0]
        while cuts[-1] < len(boxes):
            done = total[cuts[-1] - 1] if cuts[-1] else 0
            cuts.append(max(cuts[-1] + 1, int(np.searchsorted(total, done + self.batch, "right"))))
        out_box, out_point = [], []
        for s, e in zip(cuts[:-1], cuts[1:]):
            b, c = boxes[s:e], count[boxes[s:e]]
            box = np.repeat(b, c)
            pos = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c - start[b], c)
            k = np.repeat(which[b], c)
            pts = self.sorted_points[k, pos]
            ok = np.all((pts >= lo[box]) & (pts <= hi[box]), axis=1)
            out_box.append(box[ok])
            out_point.append(self.order[k[ok], pos[ok]])
        if not out_box:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(out_box), np.concatenate(out_point)


def points_in_boxes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(box, point)``: (H,) int64 each, every point of ``points`` ((N, 3)) inside a box ``[lo, hi]``
    ((B, 3) each). Few boxes times few points are tested all at once; more go through a
    :class:`ProbeIndex`, whose cost follows the candidates near each box instead of B x N."""
    if len(lo) * len(points) <= DENSE_BOX_TESTS:
        inside = np.all((points[None] >= lo[:, None]) & (points[None] <= hi[:, None]), axis=2)
        box, point = np.nonzero(inside)
        return box.astype(np.int64), point.astype(np.int64)
    return ProbeIndex(points).hits(lo, hi)


def near_pairs(parts: Sequence[PartMesh], probes: Probes, radius: float) -> NearPairs:
    """Every probe within ``radius`` of the surface of a part other than its own, with that part.

    A probe is measured against part ``b`` only when it lies inside the box of one of ``b``'s
    pieces (:func:`components.component_boxes`) grown by ``radius``, looked up for all pieces at once
    (:func:`points_in_boxes`: one index over all probes). That is a necessary condition, so the result is
    the same as measuring every probe against every part; a part merged from many scattered pieces
    is searched around each piece, not over its whole box.
    """
    empty = NearPairs(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    if len(parts) < 2 or len(probes.points) == 0:
        return empty
    comp_part, lo, hi = component_boxes(parts)
    box, probe = points_in_boxes(probes.points, lo - radius, hi + radius)
    part = comp_part[box]
    n = len(probes.points)
    key = np.sort((part * n + probe)[probes.owner[probe] != part])  # by part, then probe
    key = key[np.r_[True, key[1:] != key[:-1]][:len(key)]]  # a probe near several components once
    part, probe = key // n, key % n
    first = np.searchsorted(part, np.arange(len(parts) + 1))
    out_probe, out_other, out_closest, out_dist = [], [], [], []
    for b in np.flatnonzero(first[1:] > first[:-1]):
        idx = probe[first[b]:first[b + 1]]
        q = probes.points[idx]
        closest, _ = _closest_points(_scene(parts[b].vertices, parts[b].faces), q)
        dist = np.linalg.norm(q - closest, axis=1)
        keep = dist <= radius
        out_probe.append(idx[keep])
        out_other.append(np.full(int(keep.sum()), b, np.int64))
        out_closest.append(closest[keep])
        out_dist.append(dist[keep])
    if not out_probe:
        return empty
    return NearPairs(
        np.concatenate(out_probe), np.concatenate(out_other), np.concatenate(out_closest), np.concatenate(out_dist)
    )


def near_part_distances(parts: Sequence[PartMesh], probes: Probes, radius: float) -> PartDistances:
    """The surface distance of every part pair that comes within ``radius`` (see :class:`PartDistances`)."""
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    near = near_pairs(parts, probes, radius)
    p = len(parts)
    a, b = probes.owner[near.probe], near.other
    key = np.minimum(a, b) * p + np.maximum(a, b)
    keys, inv = np.unique(key, return_inverse=True)
    dist = np.full(len(keys), np.inf)
    np.minimum.at(dist, inv.reshape(-1), near.distance)
    pairs = np.stack([keys // p, keys % p], axis=1).astype(np.int64)
    return PartDistances(pairs.reshape(-1, 2), dist, float(radius))


def part_distance_matrix(parts: Sequence[PartMesh], probes: Probes, radius: Optional[float] = None) -> np.ndarray:
    """(P, P) float64 symmetric matrix of surface-to-surface distances (0 on the diagonal).

    ``D[a, b]`` is the smallest distance from a probe of ``a`` to the surface of ``b`` or of ``b`` to
    ``a``. With ``radius`` None every pair is measured (the radius is the model's diagonal, which
    bounds every distance); otherwise pairs farther apart than ``radius`` are ``inf``.
    """
    p = len(parts)
    d = np.full((p, p), np.inf)
    np.fill_diagonal(d, 0.0)
    if p < 2:
        return d
    if radius is None:
        lo, hi = part_bounds(parts)
        radius = float(np.linalg.norm(hi.max(0) - lo.min(0)))
    near = near_part_distances(parts, probes, radius)
    d[near.pairs[:, 0], near.pairs[:, 1]] = near.distance
    d[near.pairs[:, 1], near.pairs[:, 0]] = near.distance
    return d


def nearest_other_part(parts: Sequence[PartMesh], probes: Probes, members: np.ndarray) -> Tuple[int, float]:
    """The part outside ``members`` ((P,) bool) closest to the parts inside, and its distance.

    The distance is the one of :func:`part_distance_matrix` (probes of either side to the other's
    surface), from two scenes: the members' triangles (queried by every other probe) and all other
    triangles (queried by the members' probes). Ties go to the lower part index.
    """
    members = np.asarray(members, bool)
    inner, outer = np.flatnonzero(members), np.flatnonzero(~members)
    if len(inner) == 0 or len(outer) == 0:
        raise ValueError(f"members must hold some but not all of the {len(parts)} parts")
    best = np.full(len(parts), np.inf)
    v, f, _ = _concat(parts, inner)
    q_out = ~members[probes.owner]
    if q_out.any():
        closest, _ = _closest_points(_scene(v, f), probes.points[q_out])
        np.minimum.at(best, probes.owner[q_out], np.linalg.norm(probes.points[q_out] - closest, axis=1))
    v, f, face_part = _concat(parts, outer)
    q_in = members[probes.owner]
    if q_in.any():
        closest, prim = _closest_points(_scene(v, f), probes.points[q_in])
        np.minimum.at(best, face_part[prim], np.linalg.norm(probes.points[q_in] - closest, axis=1))
    best[inner] = np.inf
    k = int(np.argmin(best))
    return k, float(best[k])


def boxes_within(lo: np.ndarray, hi: np.ndarray, gap: float) -> np.ndarray:
    """(C, 2) int64 pairs ``i < j`` (lexicographic order) whose axis-aligned boxes ``[lo, hi]``
    ((P, 3) each) come within ``gap`` on every axis.

    Sort and sweep along the axis with the fewest overlapping intervals, then the full test on those
    candidates: the work is the number of pairs overlapping on that axis, not P^2.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    p = len(lo)
    if p < 2:
        return np.zeros((0, 2), np.int64)
    best = None
    for ax in range(3):
        order = np.argsort(lo[:, ax], kind="stable")
        end = np.searchsorted(lo[order, ax], hi[order, ax] + gap, side="right")
        count = np.maximum(end - np.arange(1, p + 1), 0)
        if best is None or count.sum() < best[1].sum():
            best = (order, count)
    order, count = best
    first = np.repeat(np.arange(p), count)
    step = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    i, j = order[first], order[first + 1 + step]
    sep = np.maximum(lo[i] - hi[j], lo[j] - hi[i])
    keep = np.all(sep <= gap, axis=1)
    i, j = np.minimum(i[keep], j[keep]), np.maximum(i[keep], j[keep])
    o = np.lexsort((j, i))
    return np.stack([i[o], j[o]], axis=1).astype(np.int64)


def box_gaps(lo: np.ndarray, hi: np.ndarray, rows: Optional[np.ndarray] = None) -> np.ndarray:
    """(R, P) float64 Euclidean distance between the boxes ``rows`` (default all, R = P) and every
    box ``[lo, hi]`` ((P, 3) each); 0 where they overlap."""
    rows = np.arange(len(lo)) if rows is None else np.asarray(rows, np.int64)
    sep = np.maximum(lo[rows, None, :] - hi[None, :, :], lo[None, :, :] - hi[rows, None, :])
    return np.linalg.norm(np.clip(sep, 0.0, None), axis=2)
