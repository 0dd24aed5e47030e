"""Denoising: bounded-memory voxel downsampling, then statistical and radius outlier removal.

Every step keeps *input points* (not averages), so the result is always ``cloud.select(kept_index)``
and per-point attributes (instance labels, colours) survive.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.structures import PointCloud

logger = logging.getLogger(__name__)

# Voxel keys are packed into one int64; keep a safety margin below 2**63.
_MAX_KEY = 2**62


@dataclass(frozen=True)
class DenoiseConfig:
    """Denoising parameters (metres).

    voxel_size : edge of the downsampling voxel grid; None to skip unless ``target_points`` is set.
    target_points : instead of a fixed voxel size, pick one that leaves about this many points
        (within ``target_tolerance``); ignored when the cloud is already smaller.
    target_tolerance : relative tolerance on ``target_points``.
    statistical_nb_neighbors : neighbours of the statistical outlier test (0 disables it).
    statistical_std_ratio : a point is an outlier when its mean neighbour distance exceeds the global
        mean by this many standard deviations.
    radius_nb_points : minimum neighbours within ``radius`` (0 disables the radius test).
    radius : radius of the radius outlier test.
    chunk_points : points per chunk of the voxel grid (bounds the temporary memory).
    """

    voxel_size: Optional[float] = 0.01
    target_points: Optional[int] = None
    target_tolerance: float = 0.1
    statistical_nb_neighbors: int = 20
    statistical_std_ratio: float = 2.0
    radius_nb_points: int = 0
    radius: float = 0.05
    chunk_points: int = 1_000_000

    def __post_init__(self) -> None:
        if self.voxel_size is not None and not self.voxel_size > 0:
            raise InputError(f"voxel_size must be > 0 or None, got {self.voxel_size}")
        if self.target_points is not None and self.target_points < 1:
            raise InputError(f"target_points must be >= 1 or None, got {self.target_points}")
        if not 0 < self.target_tolerance < 1:
            raise InputError(f"target_tolerance must be in (0, 1), got {self.target_tolerance}")
        if self.statistical_nb_neighbors < 0 or self.radius_nb_points < 0:
            raise InputError("statistical_nb_neighbors and radius_nb_points must be >= 0")
        if self.statistical_nb_neighbors and not self.statistical_std_ratio > 0:
            raise InputError(f"statistical_std_ratio must be > 0, got {self.statistical_std_ratio}")
        if self.radius_nb_points and not self.radius > 0:
            raise InputError(f"radius must be > 0, got {self.radius}")
        if self.chunk_points < 1000:
            raise InputError(f"chunk_points must be >= 1000, got {self.chunk_points}")


@dataclass
class DenoiseResult:
    """The denoised cloud.

    cloud : ``input.select(kept_index)``.
    kept_index : (M,) int64 ascending indices into the input cloud.
    counts : points left after each step: "input", "voxel", "statistical", "radius".
    voxel_size : the voxel edge used (None when no downsampling happened).
    warnings : human-readable notes.
    """

    cloud: PointCloud
    kept_index: np.ndarray
    counts: Dict[str, int]
    voxel_size: Optional[float] = None
    warnings: List[str] = field(default_factory=list)


def _grid(points: np.ndarray, voxel_size: float) -> Tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and integer dimensions (3,) of the voxel grid over ``points``; checks key range."""
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        span = hi - lo
        cells = np.floor(span / voxel_size) + 1.0  # float64 first: huge spans must not wrap around
        n_cells = float(np.prod(cells))
    if not (np.all(np.isfinite(cells)) and n_cells < _MAX_KEY):
        raise InputError(
            f"voxel size {voxel_size:g} is too small for a scan spanning {span.tolist()} "
            f"(grid of {n_cells:.3g} cells, at most {float(_MAX_KEY):.3g}); use a larger voxel_size or check "
            "the units (coordinates this large are not a scan in metres)"
        )
    return lo, cells.astype(np.int64)


def _keys(points: np.ndarray, lo: np.ndarray, dims: np.ndarray, voxel_size: float) -> np.ndarray:
    """(n,) int64 packed voxel keys of ``points`` (n, 3)."""
    f = points - lo
    f /= voxel_size
    np.floor(f, out=f)
    ijk = f.astype(np.int64)
    del f
    np.clip(ijk, 0, dims - 1, out=ijk)  # the max corner lands exactly on the last cell
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def _sorted_runs(keys: np.ndarray):
    """Sort ``keys`` (n,) once: (order (n,), run starts (G,), run keys (G,) ascending, run lengths (G,))."""
    order = np.argsort(keys)
    ks = keys[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    return order, starts, ks[starts], np.diff(np.r_[starts, len(ks)])


def _merge_totals(parts):
    """Merge ``[(keys (G,), sums (G, 3), counts (G,)), ...]`` into one sorted, reduced triple."""
    keys = np.concatenate([k for k, _, _ in parts])
    sums = np.concatenate([s for _, s, _ in parts])
    counts = np.concatenate([c for _, _, c in parts])
    order, starts, uk, _ = _sorted_runs(keys)
    return uk, np.add.reduceat(sums[order], starts, axis=0), np.add.reduceat(counts[order], starts)


def _voxel_sums(points: np.ndarray, voxel_size: float, chunk: int):
    """Occupied voxels of ``points``: (sorted keys (M,), coordinate sums (M, 3), counts (M,), grid).

    Each chunk is reduced on its own (one sort, ``reduceat``) and the partial totals are merged
    whenever they exceed a few chunks, so the temporary memory is O(chunk + M) however large the
    cloud is. (Open3D's voxel grid needs the whole cloud copied into its own buffers and returns
    averaged points, not input indices.)
    """
    lo, dims = _grid(points, voxel_size)
    pending, pending_len, merged_len = [], 0, 0
    for start in range(0, len(points), chunk):
        p = points[start : start + chunk]
        order, starts, uk, counts = _sorted_runs(_keys(p, lo, dims, voxel_size))
        pending.append((uk, np.add.reduceat(p[order], starts, axis=0), counts))
        pending_len += len(uk)
        # Merge once the partial totals outgrow both a chunk and the merged table: memory stays
        # O(chunk + M) and each entry is merged O(log) times.
        if len(pending) > 1 and pending_len - merged_len > max(chunk, merged_len):
            pending = [_merge_totals(pending)]
            pending_len = merged_len = len(pending[0][0])
    keys, sums, counts = _merge_totals(pending) if len(pending) > 1 else pending[0]
    return keys, sums, counts, lo, dims


def voxel_representatives(points: np.ndarray, voxel_size: float, chunk_points: int = 1_000_000) -> np.ndarray:
    """Indices of one input point per occupied voxel: the one nearest the voxel's centroid.

    points : (N, 3) float64. Returns (M,) int64, ascending. Memory is bounded by the chunk size and the
    number of occupied voxels (two passes over the points).
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if len(points) == 0:
        return np.zeros(0, np.int64)
    keys, sums, counts, lo, dims = _voxel_sums(points, voxel_size, chunk_points)
    centroids = sums / counts[:, None]
    best_d = np.full(len(keys), np.inf)
    best_i = np.full(len(keys), -1, np.int64)
    for start in range(0, len(points), chunk_points):
        p = points[start : start + chunk_points]
        order, starts, uk, run = _sorted_runs(_keys(p, lo, dims, voxel_size))
        pos = np.searchsorted(keys, uk)  # this chunk's voxels in the global table
        diff = p[order] - np.repeat(centroids[pos], run, axis=0)
        d = np.einsum("ij,ij->i", diff, diff)
        mins = np.minimum.reduceat(d, starts)
        group = np.repeat(np.arange(len(uk)), run)
        hits = np.flatnonzero(d == mins[group])
        first = hits[np.r_[True, group[hits][1:] != group[hits][:-1]]]  # first minimum per voxel
        better = mins < best_d[pos]
        best_d[pos[better]] = mins[better]
        best_i[pos[better]] = order[first[better]] + start
    return np.sort(best_i)


def count_voxels(points: np.ndarray, voxel_size: float, chunk_points: int = 1_000_000) -> int:
    """Number of occupied voxels of ``points`` (N, 3) at ``voxel_size``."""
    if len(points) == 0:
        return 0
    return int(len(_voxel_sums(points, voxel_size, chunk_points)[0]))


def voxel_size_for_target(points: np.ndarray, target: int, tolerance: float = 0.1, chunk_points: int = 1_000_000,
                          max_iterations: int = 12) -> float:
    """A voxel edge that leaves about ``target`` occupied voxels (within ``tolerance`` when reachable).

    Scanned points lie on surfaces, so the count scales roughly with ``1 / voxel_size**2``; the search
    uses that update and falls back to bisection on the log of the size when it overshoots.
    """
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    if diag <= 0:
        return 1.0
    size = diag / np.sqrt(target)
    lo_size, hi_size = 0.0, np.inf  # lo: too many voxels, hi: too few
    best, best_err = size, np.inf
    for _ in range(max_iterations):
        n = count_voxels(points, size, chunk_points)
        err = abs(n / target - 1.0)
        if err < best_err:
            best, best_err = size, err
        if err <= tolerance:
            break
        if n > target:
            lo_size = max(lo_size, size)
        else:
            hi_size = min(hi_size, size)
        guess = size * np.sqrt(n / target)
        if not lo_size < guess < hi_size:
            guess = np.sqrt(lo_size * hi_size) if np.isfinite(hi_size) and lo_size > 0 else guess
        size = float(guess)
    return float(best)


def _o3d_cloud(points: np.ndarray):
    o3d = open3d()

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pcd


def statistical_inliers(points: np.ndarray, nb_neighbors: int, std_ratio: float) -> np.ndarray:
    """(K,) int64 indices of ``points`` (N, 3) kept by Open3D's statistical outlier removal."""
    if len(points) <= nb_neighbors:
        return np.arange(len(points), dtype=np.int64)
    _, ind = _o3d_cloud(points).remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return np.asarray(ind, dtype=np.int64)


def radius_inliers(points: np.ndarray, nb_points: int, radius: float) -> np.ndarray:
    """(K,) int64 indices of ``points`` (N, 3) with at least ``nb_points`` neighbours within ``radius``."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    _, ind = _o3d_cloud(points).remove_radius_outlier(nb_points=nb_points, radius=radius)
    return np.asarray(ind, dtype=np.int64)


def denoise(cloud: PointCloud, config: DenoiseConfig = DenoiseConfig()) -> DenoiseResult:
    """Voxel-downsample ``cloud`` and drop statistical / radius outliers (see :class:`DenoiseConfig`).

    Returns a :class:`DenoiseResult` whose ``kept_index`` indexes the input. An empty cloud gives an
    empty result with a warning.
    """
    if not isinstance(cloud, PointCloud):
        raise InputError(f"denoise expects a PointCloud, got {type(cloud).__name__}")
    warnings: List[str] = []
    n = len(cloud)
    counts = {"input": n}
    if n == 0:
        warnings.append("empty scan: nothing to denoise")
        logger.warning("%s: %s", cloud.source_file or "scan", warnings[-1])
        return DenoiseResult(cloud, np.zeros(0, np.int64), {**counts, "voxel": 0, "statistical": 0, "radius": 0},
                             None, warnings)
    pts = cloud.points
    size = config.voxel_size
    if config.target_points is not None and n > config.target_points:
        size = voxel_size_for_target(pts, config.target_points, config.target_tolerance, config.chunk_points)
        logger.debug("voxel size %.4g for a target of %d points", size, config.target_points)
    elif config.target_points is not None:
        size = None
    if size is not None:
        kept = voxel_representatives(pts, size, config.chunk_points)
    else:
        kept = np.arange(n, dtype=np.int64)
    counts["voxel"] = len(kept)
    if config.statistical_nb_neighbors:
        kept = kept[statistical_inliers(pts[kept], config.statistical_nb_neighbors, config.statistical_std_ratio)]
    counts["statistical"] = len(kept)
    if config.radius_nb_points:
        kept = kept[radius_inliers(pts[kept], config.radius_nb_points, config.radius)]
    counts["radius"] = len(kept)
    kept = np.sort(kept)
    if len(kept) == 0:
        warnings.append(f"denoising removed all {n} points")
        logger.warning("%s: %s", cloud.source_file or "scan", warnings[-1])
    logger.debug("denoise counts %s", counts)
    return DenoiseResult(cloud.select(kept), kept, counts, size, warnings)
