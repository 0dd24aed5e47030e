"""Planar surfaces of a point cloud: seeded RANSAC, repeated extraction, merging of depth layers.

Written here rather than with Open3D's ``segment_plane`` because that one is not reproducible:
with Open3D 0.20, the same points, the same ``o3d.utility.random.seed`` and one thread give different
planes from call to call, and the batch pipeline needs the same output for the same input. This
RANSAC draws from a ``numpy.random.Generator``, scores all hypotheses at once on an evaluation subset
(vectorised), and mixes global triplets with *local* ones (two points among the first one's
neighbours), which find small planes — a wall behind furniture holding 2 % of the points — that
global triplets almost never sample (probability ``w**3`` per draw instead of about ``w``).

The one plane fit of the project: the scan front-end's support planes
(:mod:`scan2cad_jrd.frontend.support`) and the floor of a photo reconstruction
(:mod:`scan2cad_jrd.photos.gravity`) both use it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import List, NamedTuple, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.geometry.resample import resample

logger = logging.getLogger(__name__)


def fit_plane(points: np.ndarray) -> Tuple[np.ndarray, float]:
    """Least-squares plane through ``points`` (K, 3), K >= 3: (unit normal (3,), d) with n . x = d."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in degrees between the lines along unit vectors ``a`` and ``b`` (sign ignored), 0..90."""
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0))))


@dataclass(frozen=True)
class Surface:
    """A planar surface, possibly made of several parallel layers (quantised depth, a slab's band).

    normal : (3,) unit normal; d : offset of the best-supported layer (``normal . x = d``);
    d_lo, d_hi : the lowest and highest layer offsets along ``normal``; count : RANSAC inliers;
    band : the inlier distance the surface was accepted at (its noise scale, >= the threshold).
    """

    normal: np.ndarray
    d: float
    d_lo: float
    d_hi: float
    count: int
    band: float = 0.0

    def flipped(self) -> "Surface":
        return Surface(-self.normal, -self.d, -self.d_hi, -self.d_lo, self.count, self.band)

    def inliers(self, points: np.ndarray, thr: float) -> np.ndarray:
        """(K,) int64 indices of ``points`` (N, 3) within ``max(thr, band)`` of any layer."""
        t = max(thr, self.band)
        s = points @ self.normal
        return np.flatnonzero((s >= self.d_lo - t) & (s <= self.d_hi + t))

    def as_plane(self, offset: Optional[float] = None) -> np.ndarray:
        """(4,) ``(n, d)`` of the best layer, or of ``offset``."""
        return np.r_[self.normal, self.d if offset is None else offset]


@dataclass(frozen=True)
class PlaneSearchConfig:
    """Repeated RANSAC.

    distance_threshold : inlier distance (m). iterations : hypotheses per plane.
    local_fraction : share of hypotheses drawn as local triplets (see module doc).
    neighbours : neighbourhood size of local triplets. eval_points : points scoring all hypotheses.
    refine_top : best hypotheses refitted by least squares before the winner is chosen.
    max_planes : surfaces returned at most. min_inlier_fraction : a plane's share of the points.
    max_shoulder_ratio : planarity test (see :func:`shoulder_ratio`).
    max_band_factor : a plane failing the planarity test at the threshold t is refitted and tested
        again at 2t, 4t, ... up to this many t (a far wall with 3 cm depth noise is a plane at 6 cm;
        a volume or a curved cap fails at every scale); 1 disables.
    min_extent_per_band : a plane accepted at a widened band must span at least this many bands in
        its smaller in-plane direction.
    max_rejections : stop after this many rejected planes in a row.
    layer_merge_distance : parallel planes closer than this are layers of one surface.
    merge_tilt_deg : "parallel" for layer merging. max_points : RANSAC runs on a seeded subset of at
    most this many points. seed : seed of the subset and the hypotheses.
    """

    distance_threshold: float = 0.02
    iterations: int = 600
    local_fraction: float = 0.5
    neighbours: int = 48
    eval_points: int = 4000
    refine_top: int = 8
    max_planes: int = 8
    min_inlier_fraction: float = 0.02
    max_shoulder_ratio: float = 0.7
    max_band_factor: float = 4.0
    min_extent_per_band: float = 10.0
    max_rejections: int = 3
    layer_merge_distance: float = 0.08
    merge_tilt_deg: float = 5.0
    max_points: int = 30_000
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.distance_threshold > 0 or self.iterations < 1 or self.max_planes < 1:
            raise InputError("distance_threshold must be > 0, iterations and max_planes >= 1")
        if not 0 <= self.local_fraction <= 1 or self.neighbours < 3 or self.eval_points < 10:
            raise InputError("local_fraction must be in [0, 1], neighbours >= 3, eval_points >= 10")
        if not 0 < self.min_inlier_fraction < 1:
            raise InputError(f"min_inlier_fraction must be in (0, 1), got {self.min_inlier_fraction}")


class PlaneFit(NamedTuple):
    """normal (3,) unit; d : offset (n . x = d); inliers : (K,) int64 indices within the threshold."""

    normal: np.ndarray
    d: float
    inliers: np.ndarray


def shoulder_ratio(distances: np.ndarray, thr: float) -> float:
    """Planarity of a plane from the unsigned distances (N,) of all points to it: points in (t, 2t]
    over points in [0, t]. A uniform profile (a slab cut through a volume, a curved cap) gives 1.0;
    Gaussian noise with sigma = t gives 0.40, sigma = 1.5 t gives 0.64."""
    near = np.count_nonzero(distances <= thr)
    return np.count_nonzero((distances > thr) & (distances <= 2 * thr)) / max(near, 1)


def ransac_plane(points: np.ndarray, config: PlaneSearchConfig, rng: np.random.Generator) -> Optional[PlaneFit]:
    """The best-supported plane of ``points`` (N, 3), N >= 3, or None when no hypothesis is valid."""
    n = len(points)
    if n < 3:
        return None
    thr = config.distance_threshold
    n_local = int(round(config.iterations * config.local_fraction)) if n > 3 else 0
    tri = [rng.integers(0, n, (config.iterations - n_local, 3))]
    if n_local:
        k = min(config.neighbours, n)
        seeds = rng.integers(0, n, n_local)
        _, nb = cKDTree(points).query(points[seeds], k=k)
        pick = rng.integers(1, k, (n_local, 2))
        rows = np.arange(n_local)
        tri.append(np.c_[seeds, nb[rows, pick[:, 0]], nb[rows, pick[:, 1]]])
    tri = np.concatenate(tri)
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return None
    normals = normals[ok] / norm[ok, None]
    offsets = np.einsum("ij,ij->i", normals, a[ok])
    ev = resample(points, config.eval_points, rng, pad=False, sort=False)
    counts = np.concatenate([
        np.count_nonzero(np.abs(ev @ normals[s:s + 256].T - offsets[s:s + 256]) <= thr, axis=0)
        for s in range(0, len(normals), 256)
    ])
    best_n, best_d, best_c = None, 0.0, -1
    for h in np.argsort(-counts, kind="stable")[: config.refine_top]:
        inl = ev[np.abs(ev @ normals[h] - offsets[h]) <= thr]
        if len(inl) < 3:
            continue
        nn, dd = fit_plane(inl)
        cnt = int(np.count_nonzero(np.abs(ev @ nn - dd) <= thr))
        if cnt > best_c:
            best_n, best_d, best_c = nn, dd, cnt
    if best_n is None:
        return None
    for _ in range(2):  # refit on all points
        inl = np.flatnonzero(np.abs(points @ best_n - best_d) <= thr)
        if len(inl) < 3:
            break
        best_n, best_d = fit_plane(points[inl])
    return PlaneFit(best_n, best_d, np.flatnonzero(np.abs(points @ best_n - best_d) <= thr))


def _minor_extent(points: np.ndarray, normal: np.ndarray) -> float:
    """The smaller in-plane extent (m) of ``points`` (K, 3) on a plane with unit ``normal``."""
    if len(points) < 3:
        return 0.0
    q = points - points.mean(0)
    q -= np.outer(q @ normal, normal)
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    return float(np.ptp(q @ vt[1]))


def extract_planes(points: np.ndarray, config: PlaneSearchConfig) -> List[Surface]:
    """Planar surfaces of ``points`` (N, 3), found by repeated :func:`ransac_plane`.

    Runs on a seeded subset of ``max_points``; each plane's inliers are removed before the next
    search. Planes failing the planarity test (:func:`shoulder_ratio` on all points) are rejected. A
    plane parallel to an earlier surface and within ``layer_merge_distance`` of it is another layer of
    that surface (depth sensors quantise far walls into layers a few cm apart) and does not use up
    one of the ``max_planes``.
    """
    rng = np.random.default_rng(config.seed)
    sub = resample(points, config.max_points, rng, pad=False)
    min_count = max(3, int(np.ceil(config.min_inlier_fraction * len(sub))))
    thr = config.distance_threshold
    remaining = np.ones(len(sub), bool)
    surfaces: List[Surface] = []
    rejected = 0
    for k in range(3 * config.max_planes):
        idx = np.flatnonzero(remaining)
        if len(idx) < min_count or rejected >= config.max_rejections:
            break
        fit = ransac_plane(sub[idx], config, rng)
        if fit is None or len(fit.inliers) < min_count:
            break  # the best plane left is too small: so is every other
        remaining[idx[fit.inliers]] = False
        normal, d, band = fit.normal, fit.d, thr
        ratio = shoulder_ratio(np.abs(sub @ normal - d), band)
        while ratio > config.max_shoulder_ratio and 2 * band <= config.max_band_factor * thr + 1e-12:
            band *= 2  # a noisier plane? test it at twice the scale
            near = idx[np.abs(sub[idx] @ normal - d) <= band]
            if len(near) < 3:
                break
            normal, d = fit_plane(sub[near])
            ratio = shoulder_ratio(np.abs(sub @ normal - d), band)
        if ratio > config.max_shoulder_ratio:
            logger.debug("plane %d (normal %s, %d inliers) rejected: shoulder ratio %.2f up to %.3g m (not a thin "
                         "plane)", k, np.round(fit.normal, 3), len(fit.inliers), ratio, band)
            rejected += 1
            continue
        inl = idx[np.abs(sub[idx] @ normal - d) <= band]
        remaining[inl] = False
        if band > thr and _minor_extent(sub[inl], normal) < config.min_extent_per_band * band:
            # a band that is thick for the patch's size is a piece of a curved or bulky shape
            logger.debug("plane %d rejected: %.3g m band on a %.3g m patch", k, band, _minor_extent(sub[inl], normal))
            rejected += 1
            continue
        rejected = 0
        new = Surface(normal, d, d, d, len(inl), band if band > thr else 0.0)
        merged = merge_layers(surfaces + [new], config)
        if len(merged) > len(surfaces) and len(surfaces) >= config.max_planes:
            break
        surfaces = merged
    return surfaces


def merge_layers(surfaces: List[Surface], config: PlaneSearchConfig) -> List[Surface]:
    """Merge parallel surfaces (within ``merge_tilt_deg``) whose layer ranges come within
    ``layer_merge_distance``; the merged surface keeps the normal of the first and the offset of the
    better supported. Order is kept (first occurrence)."""
    out = list(surfaces)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if angle_deg(a.normal, b.normal) > config.merge_tilt_deg:
                    continue
                if a.normal @ b.normal < 0:
                    b = b.flipped()
                if max(b.d_lo - a.d_hi, a.d_lo - b.d_hi) <= config.layer_merge_distance:
                    best = a.d if a.count >= b.count else b.d
                    out[i] = Surface(a.normal, best, min(a.d_lo, b.d_lo), max(a.d_hi, b.d_hi), a.count + b.count,
                                     max(a.band, b.band))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


def with_min_fraction(config: PlaneSearchConfig, fraction: float, seed_offset: int) -> PlaneSearchConfig:
    """The same search with another minimum inlier share and a derived seed."""
    return replace(config, min_inlier_fraction=fraction, seed=config.seed * 1000 + seed_offset)
