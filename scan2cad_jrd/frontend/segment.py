"""Instance segmentation of a gravity-aligned scan with its floor and walls removed.

Open3D's DBSCAN groups the points into connected clusters. Objects that touch (a chair pushed under
a table, a lamp on a desk) end up in one cluster, so a second pass splits a cluster at its highest
large horizontal surface: the surface (a table top) is taken out, the rest is re-clustered, and the
pieces that hang from the surface without rising above it (legs, aprons, drawers) go back to it
while pieces that rise above it (a chair pushed under a table, an object standing on it) become
objects of their own; small pieces go to their nearest neighbour. A surface splits only when it is
a free top: a board that an object's own frame surrounds (a shelf board between a bookcase's side
panels) splits nothing, and a piece that rises from its edge across its width (a chair's back, a
sofa's back) stays with it (:func:`split_cluster`). Then merge passes undo over-segmentation of
sparse scans: a cluster hanging in the air (a far table top that fell apart from its legs) absorbs
what stands under it, small floor-standing fragments (a leg seen by a few pixels) join their
nearest object, and pieces inside a bigger object's box (a leg under its top, also across a gap
that the scan left between them) join it. Scans that come segmented are taken as they are (:func:`instances_from_attribute`,
:func:`instances_from_folder`).

Large clouds (more than ``max_points``) are clustered on one representative point per voxel (the
voxel chosen to leave about ``max_points`` of them, and small enough that every ``eps`` ball still
holds many of them); every point then takes the instance of its nearest representative (KD-tree).
Time and memory then grow with ``max_points``, plus O(N log M) for the label propagation, instead
of with the density of the scan.

Input clouds are in the gravity frame (Z up, floor at Z = 0, metres).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.frontend.denoise import voxel_representatives, voxel_size_for_target
from scan2cad_jrd.frontend.remnants import RemnantConfig, is_thin_panel, join_by_target, merge_remnants
from scan2cad_jrd.geometry.footprint import principal_extents
from scan2cad_jrd.io.points import POINT_SUFFIXES, read_points
from scan2cad_jrd.structures import PointCloud

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SegmentConfig:
    """Instance segmentation parameters (metres, gravity frame).

    eps : DBSCAN neighbourhood radius (about 2-3x the point spacing).
    adaptive_eps_factor : for sparse scans, raise eps to this many times the median nearest-neighbour
        spacing of the cloud when that is larger (0 disables); with Poisson-like sampling 4x the median
        spacing holds about 12 neighbours on a surface, enough for ``min_points`` = 8.
    min_points : DBSCAN core-point neighbour count.
    min_cluster_points : smaller clusters are noise.
    min_size, max_size : an instance's largest bounding-box extent must lie in this range; larger
        clusters (left-over walls, a whole merged room) are first split (``oversize_splits``), what
        stays larger is dropped with a warning.
    oversize_splits, oversize_shrink : a cluster larger than ``max_size`` is re-clustered with eps
        times ``oversize_shrink``, its pieces still too large again, up to ``oversize_splits``
        times (see :func:`split_oversized`); 0: never. Off by default: on ScanNet scene0000_00 it
        turns 4 dropped room-sized clusters into 83 pieces (median best IoU of the furniture 0 ->
        0.17) but finds no more furniture at IoU 0.5 (1/22), and a uniformly sampled huge object
        crumbles into fragments instead of being reported (tests/frontend/test_process.py).
    min_top_height : an instance must reach at least this height (drops floor residue).
    max_bottom_height : an instance must start below this height (drops ceiling lamps); None: no limit.
    split : run the split pass on every cluster.
    surface_band : half-thickness of the horizontal slab searched for a surface.
    surface_min_fraction : a surface holds at least this fraction of its cluster's points.
    surface_min_area : occupied XY area (cells of ``surface_cell``) a surface must cover.
    surface_min_height : surfaces lower than this never split a cluster.
    low_surface_min_area : the area needed below ``through_min_height`` (coffee tables qualify,
        chair seats do not).
    through_min_height : only surfaces this high split off pieces that pass by their level (a
        chair back next to a table top); lower ones only split off what sits on them.
    surface_cell : XY cell edge for the surface-area estimate.
    merge_floating, floating_min_height, floating_gap : see :func:`merge_floating`.
    fragment_points, fragment_distance, fragment_max_bottom : see :func:`merge_fragments` (0 points:
        off).
    enclosed_share, enclosed_gap, enclosed_inside, enclosed_margin : see :func:`merge_enclosed`
        (``enclosed_share`` 0: off).
    strip_max_thickness, strip_min_length, strip_max_top : a low vertical strip (footprint at most
        ``strip_max_thickness`` thick across its principal axis and at least ``strip_min_length``
        long, top at most ``strip_max_top`` high) is dropped as what the wall removal left of a wall
        or skirting board (:func:`is_wall_strip`; ``strip_min_length`` 0: off). On generated rooms
        such strips (6-9 cm thick, 0.6-3.3 m long) were exported as "cabinets" and "displays".
    above_margin, rise_fraction : a piece with more than ``rise_fraction`` of its points higher than
        ``above_margin`` above the surface is its own object.
    back_min_span, back_edge_share : a rising piece whose footprint above the surface spans at least
        ``back_min_span`` of the surface's extent along the piece's major axis and lies, across it,
        in the outer ``back_edge_share`` of the surface (or beyond it) is the back of the surface's
        object (:func:`is_back_of`; ``back_min_span`` 0: off).
    surround_share : a surface at least this share of whose points lie inside the footprint of a
        piece that passes through its level (below and above it) is a board inside that piece's
        frame and splits nothing (:func:`surrounds`; 0: off).
    leg_gap, leg_max_width : see :func:`merge_enclosed` (``leg_gap`` 0: off).
    remnants : thin floor-standing panels and unsupported pieces join the nearest bigger cluster
        (:func:`~scan2cad_jrd.frontend.remnants.merge_remnants`; ``remnants.distance`` 0: off), and
        the panels that joined nothing are dropped (``remnants.drop_panels``): on 10 generated depth
        rooms and their reconstructed meshes these were 9 of the 15 spurious objects (wall pieces
        the support stage did not find, a table's cut-off side, pieces of a table top or a chair).
    max_points : clouds with more points are clustered on voxel representatives (about this many,
        the voxel at most ``eps / min_voxel_ratio``) and the labels propagated to every point by
        nearest representative; point-count thresholds then count representatives. 0: never.
    min_voxel_ratio : see ``max_points`` (2.5 keeps about 20 representatives in an ``eps`` disc of
        a surface, well above ``min_points``).
    spacing_samples : on large clouds the median nearest-neighbour spacing (for
        ``adaptive_eps_factor``) is estimated from this many random points (seeded), each against
        the whole cloud.
    """

    eps: float = 0.05
    adaptive_eps_factor: float = 4.0
    min_points: int = 8
    min_cluster_points: int = 50
    min_size: float = 0.05
    max_size: float = 3.5
    oversize_splits: int = 0
    oversize_shrink: float = 0.7
    min_top_height: float = 0.03
    max_bottom_height: Optional[float] = 2.0
    split: bool = True
    surface_band: float = 0.02
    surface_min_fraction: float = 0.1
    surface_min_area: float = 0.15
    surface_min_height: float = 0.25
    low_surface_min_area: float = 0.3
    through_min_height: float = 0.55
    surface_cell: float = 0.05
    fragment_points: int = 150
    fragment_distance: float = 0.25
    fragment_max_bottom: float = 0.1
    enclosed_share: float = 0.35
    enclosed_gap: float = 0.08
    enclosed_inside: float = 0.8
    enclosed_margin: float = 0.05
    strip_max_thickness: float = 0.1
    strip_min_length: float = 0.6
    strip_max_top: float = 0.6
    merge_floating: bool = True
    floating_min_height: float = 0.15
    floating_gap: float = 0.6
    above_margin: float = 0.05
    rise_fraction: float = 0.1
    back_min_span: float = 0.7
    back_edge_share: float = 0.3
    surround_share: float = 0.8
    leg_gap: float = 0.6
    leg_max_width: float = 0.2
    remnants: RemnantConfig = field(default_factory=RemnantConfig)
    max_points: int = 100_000
    min_voxel_ratio: float = 2.5
    spacing_samples: int = 20_000

    def __post_init__(self) -> None:
        if not self.eps > 0 or self.min_points < 1 or self.min_cluster_points < 1:
            raise InputError("eps must be > 0 and min_points, min_cluster_points >= 1")
        if not 0 <= self.min_size < self.max_size:
            raise InputError(f"need 0 <= min_size < max_size, got {self.min_size}, {self.max_size}")
        if not (self.surface_band > 0 and self.surface_cell > 0 and 0 < self.surface_min_fraction < 1):
            raise InputError("surface_band, surface_cell must be > 0 and surface_min_fraction in (0, 1)")
        if self.oversize_splits < 0 or not 0 < self.oversize_shrink < 1:
            raise InputError(f"need oversize_splits >= 0 and oversize_shrink in (0, 1), got {self.oversize_splits}, "
                             f"{self.oversize_shrink}")
        if self.strip_max_thickness < 0 or self.strip_min_length < 0 or self.strip_max_top < 0:
            raise InputError("strip_max_thickness, strip_min_length and strip_max_top must be >= 0")
        if not (0 <= self.enclosed_share < 1 and self.enclosed_gap >= 0 and 0 < self.enclosed_inside <= 1
                and self.enclosed_margin >= 0):
            raise InputError("need 0 <= enclosed_share < 1, enclosed_gap >= 0, 0 < enclosed_inside <= 1 and "
                             f"enclosed_margin >= 0, got {self.enclosed_share}, {self.enclosed_gap}, "
                             f"{self.enclosed_inside}, {self.enclosed_margin}")
        if not (0 <= self.back_min_span <= 1 and 0 < self.back_edge_share <= 0.5 and 0 <= self.surround_share <= 1
                and self.leg_gap >= 0 and self.leg_max_width >= 0):
            raise InputError("need back_min_span, surround_share in [0, 1], back_edge_share in (0, 0.5] and leg_gap, "
                             f"leg_max_width >= 0, got {self.back_min_span}, {self.surround_share}, "
                             f"{self.back_edge_share}, {self.leg_gap}, {self.leg_max_width}")
        if self.max_points and self.max_points < 1000:
            raise InputError(f"max_points must be 0 (off) or >= 1000, got {self.max_points}")
        if not self.min_voxel_ratio >= 1 or self.spacing_samples < 100:
            raise InputError(f"need min_voxel_ratio >= 1 and spacing_samples >= 100, got "
                             f"{self.min_voxel_ratio}, {self.spacing_samples}")


@dataclass
class SegmentResult:
    """Instances of a scan.

    instances : per instance, (K_i,) int64 ascending indices into the segmented cloud.
    labels : (N,) int64 instance number per point (position in ``instances``), -1 for noise/dropped.
    warnings : human-readable notes.
    n_split : pieces added by the split pass (before size filtering).
    ids : per instance, its id in the source labelling (the attribute value, or the position).
    n_merged : clusters merged into others (floating tops onto their legs, small fragments).
    oversized : per cluster dropped as larger than ``max_size`` (a merged room, a wall), (K_i,)
        int64 ascending indices into the segmented cloud (for a fallback segmentation of them).
    """

    instances: List[np.ndarray]
    labels: np.ndarray
    warnings: List[str] = field(default_factory=list)
    n_split: int = 0
    ids: List[int] = field(default_factory=list)
    n_merged: int = 0
    oversized: List[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.instances)


def median_spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance of ``points`` (N, 3) (0 for fewer than 2 points)."""
    if len(points) < 2:
        return 0.0
    o3d = open3d()

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64))
    return float(np.median(np.asarray(pcd.compute_nearest_neighbor_distance())))


def sampled_median_spacing(points: np.ndarray, n_samples: int, seed: int = 0) -> float:
    """Median nearest-neighbour distance of ``n_samples`` random points of ``points`` (N, 3), each
    against the whole cloud: an unbiased estimate of :func:`median_spacing` at a fraction of its cost."""
    if len(points) < 2:
        return 0.0
    if len(points) <= n_samples:
        return median_spacing(points)
    pick = np.random.default_rng(seed).choice(len(points), n_samples, replace=False)
    dist = cKDTree(points).query(points[pick], k=2)[0][:, 1]
    return float(np.median(dist))


def dbscan_labels(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """(N,) int64 Open3D DBSCAN labels of ``points`` (N, 3); -1 is noise."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    o3d = open3d()

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64))
    return np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False), np.int64)


def _groups(labels: np.ndarray) -> List[np.ndarray]:
    """Index arrays of each label >= 0, ordered by label."""
    valid = np.flatnonzero(labels >= 0)
    if len(valid) == 0:
        return []
    order = valid[np.argsort(labels[valid], kind="stable")]
    cuts = np.flatnonzero(np.diff(labels[order])) + 1
    return np.split(order, cuts)


def find_surface_height(z: np.ndarray, xy: np.ndarray, config: SegmentConfig) -> Optional[float]:
    """Height of the highest large horizontal surface among points ``z`` (K,), ``xy`` (K, 2), or None.

    A sliding slab of half-thickness ``surface_band`` (step half of it) is moved up the cluster; a
    slab qualifies when it holds ``surface_min_fraction`` of the points, is above
    ``surface_min_height`` and covers ``surface_min_area`` (``low_surface_min_area`` below
    ``through_min_height``, so chair seats do not qualify but coffee tables do). The height is refined
    to the mean z of the slab's points.
    """
    if len(z) == 0:
        return None
    w = config.surface_band
    zs = np.sort(z)
    centres = np.arange(max(zs[0], config.surface_min_height), zs[-1] + w, w / 2)
    if len(centres) == 0:
        return None
    counts = np.searchsorted(zs, centres + w, side="right") - np.searchsorted(zs, centres - w, side="left")
    ok = np.flatnonzero(counts >= config.surface_min_fraction * len(z))
    for i in ok[::-1]:
        # Take the local maximum of the slab count around this centre.
        j = i
        while j + 1 < len(counts) and counts[j + 1] > counts[j]:
            j += 1
        while j - 1 >= 0 and counts[j - 1] > counts[j]:
            j -= 1
        band = np.abs(z - centres[j]) <= w
        h = float(z[band].mean())
        need = config.surface_min_area if h >= config.through_min_height else config.low_surface_min_area
        cells = np.unique(np.floor(xy[band] / config.surface_cell).astype(np.int64), axis=0)
        if len(cells) * config.surface_cell**2 >= need:
            return h
    return None


def _quantile_range(values: np.ndarray, q: float = 0.02) -> Tuple[float, float]:
    lo, hi = np.quantile(values, [q, 1.0 - q])
    return float(lo), float(hi)


def is_back_of(piece_xy: np.ndarray, surface_xy: np.ndarray, config: SegmentConfig) -> bool:
    """Whether a piece rising above a surface is the back of the surface's own object.

    ``piece_xy`` (P, 2): the footprint of the piece's points above the surface; ``surface_xy``
    (S, 2): the surface's points. In the frame of the piece's principal footprint axes, the piece
    spans at least ``back_min_span`` of the surface's extent along its major axis and lies, across
    it, in the outer ``back_edge_share`` of the surface or beyond (its median there): a chair's or a
    sofa's back rising from the rear edge of the seat, a headboard. What stands *on* a top (a mug,
    a box, a monitor on a desk) is narrower than the top or stands inside it. Fixes: the 1.24 m
    IKEA AGAM chair and the INGOLF chair were cut into a back and the rest at the seat
    (``benchmarks/results/real_cad.md``). Limit: a television on a stand of about its width, at the
    stand's rear edge, is taken for the stand's back.
    """
    if config.back_min_span <= 0 or len(piece_xy) < 3 or len(surface_xy) < 3:
        return False
    centred = piece_xy - piece_xy.mean(0)
    _, vecs = np.linalg.eigh(centred.T @ centred)  # ascending: column 1 is the major axis
    minor, major = vecs[:, 0], vecs[:, 1]
    p0, p1 = _quantile_range(piece_xy @ major)
    s0, s1 = _quantile_range(surface_xy @ major)
    span = (min(p1, s1) - max(p0, s0)) / max(s1 - s0, 1e-9)
    v0, v1 = _quantile_range(surface_xy @ minor)
    across = float(np.median(piece_xy @ minor))
    edge = config.back_edge_share * (v1 - v0)
    return span >= config.back_min_span and (across <= v0 + edge or across >= v1 - edge)


def surrounds(piece_xy: np.ndarray, surface_xy: np.ndarray, share: float) -> bool:
    """Whether at least ``share`` of the points ``surface_xy`` (S, 2) lie inside the convex hull of
    ``piece_xy`` (P, 2) (False for a degenerate hull or ``share`` 0)."""
    if share <= 0 or len(piece_xy) < 3 or len(surface_xy) == 0:
        return False
    try:
        hull = ConvexHull(piece_xy)
        inside = Delaunay(piece_xy[hull.vertices]).find_simplex(surface_xy) >= 0
    except QhullError:
        return False
    return float(np.mean(inside)) >= share


def split_cluster(points: np.ndarray, config: SegmentConfig) -> List[np.ndarray]:
    """Split one cluster (points (K, 3), gravity frame) at its highest large horizontal surface.

    The surface's main band component is taken out and the rest re-clustered. A piece is an object
    of its own when more than ``rise_fraction`` of it lies ``above_margin`` above the surface and it
    either *sits on* the surface (its bottom within two bands of it: clutter on a table) or the
    surface is at least ``through_min_height`` high (a chair back next to a table top). Every other
    piece hangs from the surface (legs, aprons, drawers) and stays with it. The surface must be a
    free top:

    * a piece that passes through the surface's level (points below it and ``min_points`` above
      ``above_margin`` over it: the top ends of side panels may be a small share) and whose
      footprint surrounds the surface (:func:`surrounds`, ``surround_share``) makes the surface a
      board inside that piece's frame, and nothing is split: a shelf board between a bookcase's
      side panels (Poly Haven's bookshelf and cabinet were cut at their shelf boards at 1.16 and
      1.66 m, their upper parts split off), a seat inside its chair's legs and back;
    * a rising piece that is the surface's back (:func:`is_back_of`) stays with it.

    Returns index arrays into ``points`` (one array, all points, when there is nothing to split).
    """
    everything = [np.arange(len(points), dtype=np.int64)]
    h = find_surface_height(points[:, 2], points[:, :2], config)
    if h is None:
        return everything
    band = np.flatnonzero(np.abs(points[:, 2] - h) <= config.surface_band)
    band_labels = dbscan_labels(points[band], config.eps, config.min_points)
    if not np.any(band_labels >= 0):
        return everything
    surface = band[band_labels == np.bincount(band_labels[band_labels >= 0]).argmax()]
    rest = np.setdiff1d(np.arange(len(points)), surface)
    if len(rest) == 0:
        return everything
    rest_labels = dbscan_labels(points[rest], config.eps, config.min_points)
    surface_xy = points[surface, :2]
    attached = [surface]  # pieces of the surface object
    separate: List[np.ndarray] = []
    for piece in _groups(rest_labels):
        idx = rest[piece]
        z = points[idx, 2]
        above = z > h + config.above_margin
        # Robust tests: a few flying pixels above a table leg must not make it an object of its own.
        rises = np.mean(above) > config.rise_fraction
        sits_on = np.quantile(z, 0.02) >= h - 2 * config.surface_band
        passes = not sits_on and np.count_nonzero(above) >= config.min_points  # below and above the surface
        if passes and surrounds(points[idx, :2], surface_xy, config.surround_share):
            return everything
        if rises and (sits_on or h >= config.through_min_height) and not is_back_of(points[idx[above], :2],
                                                                                    surface_xy, config):
            separate.append(idx)
        else:
            attached.append(idx)

    def big_enough(sel: np.ndarray) -> bool:
        return len(sel) >= config.min_cluster_points and float(np.ptp(points[sel], axis=0).max()) >= config.min_size

    big = [p for p in separate if big_enough(p)]
    small = [p for p in separate if not big_enough(p)]
    if not big:
        return everything
    groups = [np.concatenate(attached)] + big
    # Fragments and DBSCAN noise of the re-clustering go to the nearest group.
    leftovers = np.concatenate(small + [rest[rest_labels < 0]])
    if len(leftovers):
        owner = np.concatenate([np.full(len(g), i) for i, g in enumerate(groups)])
        tree = cKDTree(points[np.concatenate(groups)])
        nearest = owner[tree.query(points[leftovers], k=1)[1]]
        groups = [np.concatenate([g, leftovers[nearest == i]]) for i, g in enumerate(groups)]
    return [np.sort(g) for g in groups]


def merge_floating(points: np.ndarray, instances: List[np.ndarray], config: SegmentConfig) -> Tuple[List[np.ndarray], int]:
    """Merge clusters that hang in the air onto what holds them up.

    A far or thin-legged table often falls apart into a floating top and its legs. A cluster whose
    bottom is above ``floating_min_height`` absorbs every cluster right below it (top within
    ``floating_gap`` under its bottom) whose XY bounding box lies at least half under its own (grown
    by ``eps``): legs under a top merge, while clutter on a table (smaller than the table below it)
    does not.
    Returns ``(instances, number merged)``.
    """
    if len(instances) < 2:
        return instances, 0
    lo = np.array([points[i].min(0) for i in instances])
    hi = np.array([points[i].max(0) for i in instances])
    owner = np.arange(len(instances))
    for a in np.argsort(-lo[:, 2]):  # highest bottoms first
        if lo[a, 2] < config.floating_min_height or owner[a] != a:
            continue
        below = (hi[:, 2] <= lo[a, 2] + config.surface_band) & (hi[:, 2] >= lo[a, 2] - config.floating_gap)
        inter = np.prod(np.clip(np.minimum(hi[:, :2], hi[a, :2] + config.eps)
                                - np.maximum(lo[:, :2], lo[a, :2] - config.eps), 0, None), axis=1)
        area = np.prod(np.maximum(hi[:, :2] - lo[:, :2], config.eps), axis=1)
        inside = inter >= 0.5 * area
        for b in np.flatnonzero(below & inside & (owner == np.arange(len(instances)))):
            if b != a:
                owner[b] = a
    n = int(np.sum(owner != np.arange(len(instances))))
    merged = [np.sort(np.concatenate([instances[j] for j in np.flatnonzero(owner == i)]))
              for i in range(len(instances)) if owner[i] == i]
    return merged, n


def merge_fragments(points: np.ndarray, instances: List[np.ndarray], config: SegmentConfig) -> Tuple[List[np.ndarray], int]:
    """Merge small floor-standing clusters into the nearest larger one.

    Sparse, far or thin parts (a chair leg seen by a few pixels) fall out of their object's cluster.
    A cluster of fewer than ``fragment_points`` points that reaches down to ``fragment_max_bottom``
    joins the nearest cluster of at least that size when some point of it lies within
    ``fragment_distance``; small clutter on a table (far above the floor) is left alone.
    Returns ``(instances, number merged)``.
    """
    sizes = np.array([len(i) for i in instances])
    big = np.flatnonzero(sizes >= config.fragment_points)
    small = np.flatnonzero(sizes < config.fragment_points)
    if len(big) == 0 or len(small) == 0:
        return instances, 0
    owner = np.concatenate([np.full(sizes[b], b) for b in big])
    tree = cKDTree(points[np.concatenate([instances[b] for b in big])])
    target = np.arange(len(instances))
    for i in small:
        pts = points[instances[i]]
        if pts[:, 2].min() > config.fragment_max_bottom:
            continue
        dist, nearest = tree.query(pts, k=1, distance_upper_bound=config.fragment_distance)
        if np.isfinite(dist).any():
            target[i] = owner[nearest[np.argmin(dist)]]
    groups = {}
    for i, t in enumerate(target):
        groups.setdefault(int(t), []).append(instances[i])
    merged = [np.sort(np.concatenate(g)) for g in groups.values()]
    return merged, int(np.sum(target != np.arange(len(instances))))


def footprint_width(xy: np.ndarray) -> float:
    """The extent of ``xy`` (K, 2) across its principal axis (its minor footprint extent, m)."""
    return principal_extents(xy)[0]


def gap_below(top: np.ndarray, piece: np.ndarray, margin: float) -> float:
    """How far above the top of ``piece`` (K, 3) the lowest point of ``top`` (M, 3) over the
    piece's XY box (grown by ``margin``) and above its top lies (inf when there is none)."""
    lo, hi = piece[:, :2].min(0) - margin, piece[:, :2].max(0) + margin
    z_top = float(piece[:, 2].max())
    over = np.all((top[:, :2] >= lo) & (top[:, :2] <= hi), axis=1) & (top[:, 2] > z_top)
    return float(top[over, 2].min() - z_top) if over.any() else float("inf")


def merge_enclosed(points: np.ndarray, instances: List[np.ndarray], config: SegmentConfig) -> Tuple[List[np.ndarray], int]:
    """Merge clusters that are pieces of a bigger neighbour into it.

    A cluster ``a`` joins a cluster ``b`` when ``a`` has at most ``enclosed_share`` of ``b``'s points,
    some point of ``a`` lies within ``enclosed_gap`` of ``b``, at least ``enclosed_inside`` of ``a``'s
    points lie inside ``b``'s bounding box grown by ``enclosed_margin`` (in XY, and in Z up to
    ``enclosed_margin`` above ``b``'s top). That is a table leg cut off under its top, a chair's seat
    apart from its legs, a cabinet's plinth: on generated rooms these fragments were most of the
    spurious objects. What stands beside a bigger object (a bin by a cabinet) is outside its box, and
    what stands on it (a monitor on a desk) rises above its top, so neither joins.

    A *leg under a top* joins across a wider gap: ``a`` (inside ``b``'s box as above) whose
    footprint is at most ``leg_max_width`` across (the minor extent of its principal XY axes) and
    over whose footprint (its XY box grown by ``eps``) ``b`` has points above ``a``'s top, the lowest
    of them at most ``leg_gap`` above it. A single depth view often sees a leg and the top's upper
    face but not the top's underside or the leg's joint: the IKEA LACK, LIDEN and JOKKMOKK tables
    and Poly Haven's wooden table lost legs across 7-16 cm gaps as separate objects
    (``benchmarks/results/real_cad.md``). A bin or a chair under a table is wider than a leg.
    Smallest first, each into the biggest qualifying cluster. Returns ``(instances, number merged)``.
    """
    n = len(instances)
    if n < 2 or config.enclosed_share <= 0:
        return instances, 0
    sizes = np.array([len(i) for i in instances])
    lo = np.stack([points[i].min(0) for i in instances])
    hi = np.stack([points[i].max(0) for i in instances])
    trees = {}
    target = np.arange(n)
    m = config.enclosed_margin
    for a in np.argsort(sizes, kind="stable"):  # T clusters, T small: no hot path
        cand = np.flatnonzero((sizes * config.enclosed_share >= sizes[a]) & (target == np.arange(n)))
        cand = cand[cand != a]
        if not len(cand):
            continue
        pts = points[instances[a]]
        inside = ((pts[None, :, :2] >= lo[cand, None, :2] - m) & (pts[None, :, :2] <= hi[cand, None, :2] + m)).all(-1)
        inside &= (pts[None, :, 2] <= hi[cand, None, 2] + m)
        ok = cand[inside.mean(1) >= config.enclosed_inside]
        leg = config.leg_gap > 0 and footprint_width(pts[:, :2]) <= config.leg_max_width
        for b in ok[np.argsort(-sizes[ok], kind="stable")]:
            if b not in trees:
                trees[b] = cKDTree(points[instances[b]])
            near = np.isfinite(trees[b].query(pts, k=1, distance_upper_bound=config.enclosed_gap)[0]).any()
            if near or (leg and gap_below(points[instances[b]], pts, config.eps) <= config.leg_gap):
                target[a] = b
                break
    return join_by_target(instances, target)


def keep_instance(points: np.ndarray, config: SegmentConfig, warnings: List[str], log: bool = True) -> bool:
    """Whether an instance's ``points`` (K, 3) (gravity frame) pass the object filters: at least
    ``min_cluster_points``, largest extent in [``min_size``, ``max_size``] (larger: a warning
    appended to ``warnings``), top above ``min_top_height``, bottom below ``max_bottom_height``, no
    low wall strip (:func:`is_wall_strip`), no thin panel standing alone (``remnants.drop_panels``,
    :func:`~scan2cad_jrd.frontend.remnants.is_thin_panel`). log : log why (off: a silent check)."""
    ext = np.ptp(points, axis=0)
    size = float(ext.max())
    if len(points) < config.min_cluster_points or size < config.min_size:
        return False
    if size > config.max_size:
        msg = (f"dropped a cluster of {len(points)} points spanning {size:.2f} m (> max_size {config.max_size} m): "
               "too large for one object (a wall or merged structure?)")
        warnings.append(msg)
        if log:
            logger.warning(msg)
        return False
    if points[:, 2].max() < config.min_top_height:
        return False
    if config.max_bottom_height is not None and points[:, 2].min() > config.max_bottom_height:
        return False
    if is_wall_strip(points, config):
        logger.debug("dropped a low strip of %d points (%s m): wall residue", len(points), np.round(ext, 2).tolist())
        return False
    if config.remnants.drop_panels and is_thin_panel(points, config.remnants):
        logger.debug("dropped a thin panel of %d points (%s m): wall residue", len(points), np.round(ext, 2).tolist())
        return False
    return True


def is_wall_strip(points: np.ndarray, config: SegmentConfig) -> bool:
    """Whether ``points`` (K, 3) (gravity frame, floor at z = 0) form a low vertical strip: thin
    across the principal axis of its footprint, long along it, its top low (see
    :class:`SegmentConfig`)."""
    if config.strip_min_length <= 0 or len(points) < 3 or points[:, 2].max() > config.strip_max_top:
        return False
    xy = points[:, :2] - points[:, :2].mean(0)
    _, vecs = np.linalg.eigh(xy.T @ xy)  # ascending: column 0 is the minor axis
    along = xy @ vecs
    thickness, length = float(np.ptp(along[:, 0])), float(np.ptp(along[:, 1]))
    return thickness <= config.strip_max_thickness and length >= config.strip_min_length


def _extent(points: np.ndarray) -> float:
    return float(np.ptp(points, axis=0).max()) if len(points) else 0.0


def split_oversized(points: np.ndarray, config: SegmentConfig) -> List[np.ndarray]:
    """Pieces of a cluster (``points`` (K, 3)) larger than ``max_size``: DBSCAN again with eps times
    ``oversize_shrink`` (``min_points`` kept), pieces still larger than ``max_size`` again, at most
    ``oversize_splits`` times. A room that merged through a left-over wall strip or a chain of
    touching furniture comes apart where the links are thinner than the eps. Returns index arrays
    into ``points`` (pieces of fewer than ``min_cluster_points`` dropped as noise); a piece still too
    large after the last split is returned as it is (the size filter drops it with a warning)."""
    todo = [(np.arange(len(points), dtype=np.int64), config.eps, 0)]
    out: List[np.ndarray] = []
    while todo:
        idx, eps, depth = todo.pop()
        if _extent(points[idx]) <= config.max_size or depth >= config.oversize_splits:
            out.append(idx)
            continue
        eps = eps * config.oversize_shrink
        labels = dbscan_labels(points[idx], eps, config.min_points)
        for piece in _groups(labels):
            if len(piece) >= config.min_cluster_points:
                todo.append((idx[piece], eps, depth + 1))
    return [np.sort(i) for i in sorted(out, key=lambda a: int(a.min()))]


def _cluster(pts: np.ndarray, config: SegmentConfig,
             warnings: List[str]) -> Tuple[List[np.ndarray], int, int, List[np.ndarray]]:
    """DBSCAN, split, merge and size filters on ``pts`` (N, 3) at ``config.eps`` (no adaptation).

    Returns ``(instances, n_split, n_merged, oversized)``: index arrays into pts of the instances
    kept and of those dropped as larger than ``max_size``.
    """
    labels = dbscan_labels(pts, config.eps, config.min_points)
    instances: List[np.ndarray] = []
    n_split = 0
    clusters = []
    for cluster in _groups(labels):
        if len(cluster) < config.min_cluster_points:
            continue
        if config.oversize_splits and _extent(pts[cluster]) > config.max_size:
            parts = [cluster[p] for p in split_oversized(pts[cluster], config)]
            n_split += len(parts) - 1
            clusters.extend(parts)
        else:
            clusters.append(cluster)
    for cluster in clusters:
        pieces = split_cluster(pts[cluster], config) if config.split else [np.arange(len(cluster))]
        n_split += len(pieces) - 1
        instances.extend(cluster[p] for p in pieces)
    n_merged = 0
    if config.merge_floating:
        instances, n_merged = merge_floating(pts, instances, config)
    if config.fragment_points > 0:
        instances, n_frag = merge_fragments(pts, instances, config)
        n_merged += n_frag
    if config.enclosed_share > 0:
        instances, n_encl = merge_enclosed(pts, instances, config)
        n_merged += n_encl
    if config.remnants.distance > 0:
        ok = [keep_instance(pts[i], config, [], log=False) for i in instances]
        instances, n_rem = merge_remnants(pts, instances, config.remnants, ok)
        n_merged += n_rem
    oversized = [i for i in instances if len(i) >= config.min_cluster_points and _extent(pts[i]) > config.max_size]
    return [i for i in instances if keep_instance(pts[i], config, warnings)], n_split, n_merged, oversized


def _propagate(pts: np.ndarray, reps: np.ndarray, rep_instances: List[np.ndarray]) -> List[np.ndarray]:
    """Instances of all of ``pts`` (N, 3) from instances of its representatives ``pts[reps]``: each
    point takes the instance (or noise) of its nearest representative."""
    rep_labels = np.full(len(reps), -1, np.int64)
    for i, idx in enumerate(rep_instances):
        rep_labels[idx] = i
    nearest = cKDTree(pts[reps]).query(pts, k=1)[1]
    return _groups(rep_labels[nearest])


def segment_instances(cloud: PointCloud, config: SegmentConfig = SegmentConfig()) -> SegmentResult:
    """Cluster ``cloud`` (gravity frame, support removed) into object instances (see module doc)."""
    if not isinstance(cloud, PointCloud):
        raise InputError(f"segment_instances expects a PointCloud, got {type(cloud).__name__}")
    pts = cloud.points
    warnings: List[str] = []
    n = len(pts)
    if n == 0:
        warnings.append("no points left to segment")
        logger.warning(warnings[-1])
        return SegmentResult([], np.zeros(0, np.int64), warnings, 0, [])
    large = bool(config.max_points) and n > config.max_points
    if config.adaptive_eps_factor > 0:
        spacing = sampled_median_spacing(pts, config.spacing_samples) if large else median_spacing(pts)
        eps = max(config.eps, config.adaptive_eps_factor * spacing)
        if eps > config.eps:
            logger.debug("sparse scan: DBSCAN eps raised from %.3g to %.3g", config.eps, eps)
            config = replace(config, eps=eps)
    if large:
        voxel = min(voxel_size_for_target(pts, config.max_points), config.eps / config.min_voxel_ratio)
        reps = voxel_representatives(pts, voxel)
        logger.debug("large cloud: clustering %d representatives (voxel %.3g) of %d points", len(reps), voxel, n)
        rep_instances, n_split, n_merged, rep_oversized = _cluster(pts[reps], config, warnings)
        instances = _propagate(pts, reps, rep_instances)
        oversized = _propagate(pts, reps, rep_oversized)
    else:
        instances, n_split, n_merged, oversized = _cluster(pts, config, warnings)
    instances.sort(key=lambda a: int(a[0]))
    out = np.full(n, -1, np.int64)
    for i, idx in enumerate(instances):
        out[idx] = i
    if not instances:
        warnings.append(f"no object instances found among {n} points")
        logger.warning(warnings[-1])
    logger.debug("segmented %d instances (%d from splits, %d merged) from %d points", len(instances), n_split,
                 n_merged, n)
    oversized = sorted((np.sort(i) for i in oversized), key=lambda a: int(a[0]))
    return SegmentResult(instances, out, warnings, n_split, list(range(len(instances))), n_merged, oversized)


def instances_from_attribute(cloud: PointCloud, name: str = "instance") -> SegmentResult:
    """Instances given by the per-point attribute ``name`` (values < 0 are unlabelled)."""
    if name not in cloud.attributes:
        raise InputError(f"the cloud has no per-point attribute {name!r} (has {sorted(cloud.attributes)})",
                         cloud.source_file)
    raw = cloud.attributes[name]
    ids = np.unique(raw[raw >= 0])
    labels = np.full(len(raw), -1, np.int64)
    pos = np.searchsorted(ids, raw[raw >= 0])
    labels[raw >= 0] = pos
    warnings = [] if len(ids) else [f"attribute {name!r} labels no point with an instance (all < 0)"]
    return SegmentResult(_groups(labels), labels, warnings, 0, [int(i) for i in ids])


def instances_from_clouds(clouds: Sequence[PointCloud]) -> Tuple[PointCloud, SegmentResult]:
    """Concatenate per-object clouds into one cloud whose instance ``i`` is ``clouds[i]``.

    Returns ``(merged cloud with an "instance" attribute, SegmentResult)``. Normals/colours are kept
    only when every cloud has them; attributes only when every cloud has them.
    """
    if not clouds:
        raise InputError("no per-object clouds given")
    pts = np.concatenate([c.points for c in clouds])
    lab = np.concatenate([np.full(len(c), i, np.int64) for i, c in enumerate(clouds)])
    normals = np.concatenate([c.normals for c in clouds]) if all(c.normals is not None for c in clouds) else None
    colors = np.concatenate([c.colors for c in clouds]) if all(c.colors is not None for c in clouds) else None
    names = set.intersection(*(set(c.attributes) for c in clouds)) - {"instance"}
    attrs = {k: np.concatenate([c.attributes[k] for c in clouds]) for k in sorted(names)}
    attrs["instance"] = lab
    units = {c.units for c in clouds}
    if len(units) != 1:
        raise InputError(f"per-object clouds use different units {sorted(units)}")
    merged = PointCloud(pts, normals, colors, attrs, None, units.pop())
    return merged, instances_from_attribute(merged, "instance")


def instances_from_folder(folder: PathLike, suffixes: Optional[Sequence[str]] = None) -> Tuple[PointCloud, SegmentResult]:
    """Read every point file in ``folder`` (sorted by name) as one object; see :func:`instances_from_clouds`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of per-object point clouds", folder)
    allowed = {s.lower() for s in (suffixes or POINT_SUFFIXES)}
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in allowed)
    if not files:
        raise InputError(f"no point-cloud files ({', '.join(sorted(allowed))}) in the folder", folder)
    clouds = [read_points(p) for p in files]
    merged, result = instances_from_clouds(clouds)
    merged.source_file = str(folder)
    return merged, result
