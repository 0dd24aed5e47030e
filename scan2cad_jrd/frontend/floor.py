"""A robust floor: plane, warp, thickness, and a removal that keeps what stands on it.

Room-scale reconstructions have floors a few cm thick (fused depth noise, drift between frames) and
slightly warped; one RANSAC plane through such a slab tilts towards whatever furniture bottoms it
also catches, and a fixed band above it then cuts the feet of every object. Here:

* **levels**: the floor is measured per cell of a gravity-frame XY grid as the median of the cell's
  *lowest layer* (heights within ``max_thickness`` of the cell's 5th percentile; for the surface,
  within twice the floor's measured thickness), so furniture above the layer does not pull it up;
* **plane**: a robust plane through the cell levels: quantile regression at ``low_quantile`` (the
  floor is the lowest extended layer, even where a bed hides most of it) refined by Tukey IRLS,
  weighted by the cells' point counts, optionally with a tilt prior towards a trusted file up axis
  (a Gaussian on the two slopes, ``tilt_prior_deg``);
* **surface**: the floor's height map, each cell's level (warp up to ``max_warp``) except cells that
  stand above the morphological opening of the map (a pedestal's base disc, a mat: not floor),
  filled in from the neighbours and interpolated bilinearly;
* **band**: the floor's thickness, measured per cell *below* the surface (nothing stands below the
  floor, so that side is floor only) and mirrored above it (``band_factor`` x its
  ``band_percentile``);
* **columns**: a point inside the band is kept when the surface above it continues upward into an
  object (``column_min_points`` points within ``column_radius`` in XY, between ``column_gap`` and
  ``column_height`` above the band) and its own neighbourhood is not a horizontal patch: chair
  casters, star bases, table pedestals and legs keep their feet, the bare floor around them goes.

Limits: object parts lying flat inside the floor's thickness (a towel on the floor, the inner
bottom of a bin, a mat) cannot be told from the floor and go with it; floor that rises above the
band in patches narrower than the opening (a step, a raised tray, a second layer from drift) stays.
Stage times: ``benchmarks/results/frontend.md``; measured effect: ``benchmarks/results/floor.md``.

All heights are in metres in a gravity frame (Z up, the floor plane at Z = 0) unless said otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, NamedTuple, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError


@dataclass(frozen=True)
class FloorConfig:
    """Robust floor estimation and removal (metres, degrees).

    cell : XY cell edge of the height map.
    window : heights within this of the initial plane are floor candidates.
    max_thickness : a cell's floor layer: heights within this above the cell's 5th percentile.
    min_cell_points : a cell with fewer floor-layer points has no level of its own.
    tilt_prior_deg : standard deviation of the tilt prior about the trusted axis (when one is given).
    low_quantile : the plane fit starts from the plane with this share of the cell levels below it
        (see :func:`robust_plane`): the floor is the lowest extended layer.
    max_fit_points : the plane is fitted on an even stride of at most this many points.
    fit_tilt : False keeps the initial normal and fits only the offset (a trusted file axis).
    max_warp : cells whose level departs more than this from the plane are not floor (a rug, a
        step, the bottom of a piece of furniture); their level comes from the neighbours.
    warp_radius, raised_tolerance : a cell whose level stands more than ``raised_tolerance`` above
        the opening of the level map over (2 warp_radius + 1)² cells is an object's low surface (a
        pedestal's base, a mat), not floor (``warp_radius`` 0: no such test).
    band_percentile, band_factor : the band above the level is ``band_factor`` x this percentile of
        the depths below it.
    min_band, max_band : the band is clipped to this range.
    columns : keep band points under an object (see the module doc).
    column_radius, column_gap, column_height, column_min_points : the column test.
    flat_normal_z : a band point the column test keeps is floor after all when its local surface
        is horizontal (|normal z| above this; 1 disables): bare floor beside or under an object.
    normal_radius, normal_neighbours : the neighbourhood of that normal (PCA).
    """

    cell: float = 0.25
    window: float = 0.25
    max_thickness: float = 0.10
    min_cell_points: int = 20
    tilt_prior_deg: float = 2.0
    low_quantile: float = 0.25
    max_fit_points: int = 200_000
    fit_tilt: bool = True
    max_warp: float = 0.06
    warp_radius: int = 1
    raised_tolerance: float = 0.015
    band_percentile: float = 97.5
    band_factor: float = 1.1
    min_band: float = 0.01
    max_band: float = 0.08
    columns: bool = True
    column_radius: float = 0.03
    column_gap: float = 0.0
    column_height: float = 0.15
    column_min_points: int = 3
    flat_normal_z: float = 0.9
    normal_radius: float = 0.05
    normal_neighbours: int = 30

    def __post_init__(self) -> None:
        for name in ("cell", "window", "max_thickness", "min_band", "column_radius", "column_height"):
            if not getattr(self, name) > 0:
                raise InputError(f"FloorConfig.{name} must be > 0, got {getattr(self, name)}")
        if not self.min_band <= self.max_band:
            raise InputError(f"FloorConfig needs min_band <= max_band, got {self.min_band}, {self.max_band}")
        if not 50.0 <= self.band_percentile < 100.0:
            raise InputError(f"FloorConfig.band_percentile must be in [50, 100), got {self.band_percentile}")
        if self.max_fit_points < 1000:
            raise InputError(f"FloorConfig.max_fit_points must be >= 1000, got {self.max_fit_points}")
        if not 0.0 < self.low_quantile < 1.0:
            raise InputError(f"FloorConfig.low_quantile must be in (0, 1), got {self.low_quantile}")
        if self.min_cell_points < 3 or self.column_min_points < 1 or self.tilt_prior_deg <= 0:
            raise InputError("FloorConfig needs min_cell_points >= 3, column_min_points >= 1, tilt_prior_deg > 0")
        if self.band_factor <= 0:
            raise InputError(f"FloorConfig.band_factor must be > 0, got {self.band_factor}")
        if self.column_gap < 0 or self.max_warp < 0 or self.warp_radius < 0 or self.raised_tolerance < 0:
            raise InputError("FloorConfig needs column_gap, max_warp, warp_radius and raised_tolerance >= 0")


class CellLevels(NamedTuple):
    """Per occupied cell: ij (C, 2) int64 cell index; level (C,) float64 median of the floor layer;
    depth (C,) float64 the ``band_percentile`` depth below the level; count (C,) int64 layer points."""

    ij: np.ndarray
    level: np.ndarray
    depth: np.ndarray
    count: np.ndarray


def _cell_runs(ij: np.ndarray, values: np.ndarray):
    """Group ``values`` (N,) by cell ``ij`` (N, 2), each run sorted ascending: ``(cells (C, 2),
    run of each sorted value (N,), sorted values (N,), run starts (C,), run lengths (C,))``."""
    lo = ij.min(0)
    width = int(ij[:, 1].max() - lo[1] + 1)
    key = (ij[:, 0] - lo[0]) * width + (ij[:, 1] - lo[1])
    order = np.lexsort((values, key))
    ksort = key[order]
    starts = np.flatnonzero(np.r_[True, ksort[1:] != ksort[:-1]])
    counts = np.diff(np.r_[starts, len(ksort)])
    first = ksort[starts]
    cells = np.c_[first // width + lo[0], first % width + lo[1]]
    return cells, np.repeat(np.arange(len(starts)), counts), values[order], starts, counts


def cell_levels(xy: np.ndarray, h: np.ndarray, origin: np.ndarray, config: FloorConfig,
                layer: Optional[float] = None) -> CellLevels:
    """The floor level of each cell holding points ``xy`` (N, 2) at heights ``h`` (N,): the median
    of the heights within ``layer`` (default ``config.max_thickness``) above the cell's 5th
    percentile. Vectorised: one sort by (cell, height); in each run the layer is a prefix."""
    layer = config.max_thickness if layer is None else layer
    cells, ks, hs, starts, counts = _cell_runs(np.floor((xy - origin) / config.cell).astype(np.int64), h)
    p_lo = hs[starts + (0.05 * (counts - 1)).astype(np.int64)]
    in_layer = hs <= p_lo[ks] + layer
    n_layer = np.bincount(ks, weights=in_layer, minlength=len(cells)).astype(np.int64)
    level = 0.5 * (hs[starts + (n_layer - 1) // 2] + hs[starts + n_layer // 2])
    q = 1.0 - config.band_percentile / 100.0
    depth = level - hs[starts + (q * ((n_layer - 1) // 2)).astype(np.int64)]
    return CellLevels(cells, level, depth, n_layer)


def _tukey_weights(r: np.ndarray, scale: float, c: float = 4.685) -> np.ndarray:
    u = r / (c * max(scale, 1e-9))
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


class RobustPlane(NamedTuple):
    """z = slope_x x + slope_y y + offset; sigma : robust residual scale; inliers : (C,) bool."""

    slope_x: float
    slope_y: float
    offset: float
    sigma: float
    inliers: np.ndarray


def _weighted_plane(q: np.ndarray, z: np.ndarray, w: np.ndarray, prior: Optional[Tuple[float, float]],
                    lam: float) -> Optional[Tuple[float, float, float]]:
    """Weighted least squares ``z = a qx + b qy + c`` with a ridge ``lam`` pulling (a, b) to ``prior``."""
    design = np.c_[q, np.ones(len(z))]
    lhs = design.T @ (design * w[:, None])
    rhs = design.T @ (w * z)
    a0, b0 = prior if prior is not None else (0.0, 0.0)
    ridge = lam if prior is not None else 1e-9
    lhs[0, 0] += ridge
    lhs[1, 1] += ridge
    rhs[0] += ridge * a0
    rhs[1] += ridge * b0
    try:
        a, b, c = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        return None
    return float(a), float(b), float(c)


def robust_plane(xy: np.ndarray, z: np.ndarray, prior_slopes: Optional[Tuple[float, float]] = None,
                 prior_sigma: float = 0.035, fit_tilt: bool = True, iterations: int = 30,
                 weights: Optional[np.ndarray] = None, low_quantile: Optional[float] = None) -> RobustPlane:
    """Tukey-IRLS plane ``z = a x + b y + c`` through samples ``xy`` (C, 2), ``z`` (C,).

    weights : (C,) prior weight of each sample (e.g. its point count), multiplied into the Tukey
        weights; None: all 1.
    prior_slopes : (a0, b0) with a Gaussian prior of standard deviation ``prior_sigma`` on each
        slope (a ridge term scaled by the residual variance); None: no prior.
    fit_tilt : False fits only ``c`` (slopes fixed at the prior, or 0).
    low_quantile : start from the plane with this share of the samples below it (quantile
        regression by IRLS), then run Tukey with the scale of the samples near it: the lowest
        well-supported layer wins even when most samples lie above it (a bed hiding most of a
        floor). None: start from the median offset.
    The Tukey scale is 1.4826 x the median absolute residual of the samples Tukey keeps.
    """
    if len(z) == 0:
        raise InputError("robust_plane needs at least one sample")
    if low_quantile is not None and not 0.0 < low_quantile < 1.0:
        raise InputError(f"low_quantile must be in (0, 1), got {low_quantile}")
    a0, b0 = prior_slopes if prior_slopes is not None else (0.0, 0.0)
    base = np.ones(len(z)) if weights is None else np.asarray(weights, np.float64) / np.mean(weights)
    centre = xy.mean(0)
    q = xy - centre
    tilt = fit_tilt and len(z) >= 3
    a, b = a0, b0
    c = float(np.median(z - q @ [a, b]))
    lam = 0.0
    if low_quantile is not None:
        c = float(np.quantile(z - q @ [a, b], low_quantile))
        for _ in range(iterations):
            r = z - (q @ [a, b] + c)
            eps = max(1e-4, 0.05 * float(np.median(np.abs(r))))
            wq = base * np.where(r > 0, low_quantile, 1.0 - low_quantile) / np.maximum(np.abs(r), eps)
            if not tilt:
                c = float(np.quantile(z - q @ [a, b], low_quantile))
                break
            lam = 1e-4 ** 2 / prior_sigma ** 2 * wq.sum() / len(z)
            sol = _weighted_plane(q, z, wq, prior_slopes, lam)
            if sol is None:
                break
            done = abs(sol[0] - a) + abs(sol[1] - b) < 1e-7 and abs(sol[2] - c) < 1e-6
            a, b, c = sol
            if done:
                break
        r = z - (q @ [a, b] + c)
        below = np.abs(r[r <= 0])
        scale = max(2.0 * 1.4826 * float(np.median(below)) if len(below) else 1e-4, 1e-4)
    else:
        scale = max(1.4826 * float(np.median(np.abs(z - q @ [a, b] - c))), 1e-4)
    for _ in range(iterations):
        r = z - (q @ [a, b] + c)
        w = base * _tukey_weights(r, scale)
        if w.sum() <= 0:
            break
        if tilt:
            sol = _weighted_plane(q, z, w, prior_slopes, scale ** 2 / prior_sigma ** 2 * w.sum() / base.sum())
            if sol is None:
                break
        else:
            sol = (a, b, float(np.sum(w * (z - q @ [a, b])) / w.sum()))
        done = abs(sol[0] - a) + abs(sol[1] - b) < 1e-7 and abs(sol[2] - c) < 1e-6
        a, b, c = sol
        r = z - (q @ [a, b] + c)
        kept = _tukey_weights(r, scale) > 0
        scale = max(1.4826 * float(np.median(np.abs(r[kept]))) if kept.any() else scale, 1e-4)
        if done:
            break
    r = z - (q @ [a, b] + c)
    return RobustPlane(a, b, c - a * centre[0] - b * centre[1], scale, np.abs(r) <= 3.0 * scale)


def fit_floor_plane(points_g: np.ndarray, config: FloorConfig = FloorConfig(),
                    prior_slopes: Optional[Tuple[float, float]] = None) -> Optional[RobustPlane]:
    """The floor plane ``z = a x + b y + c`` of ``points_g`` (N, 3) in a frame whose Z is the
    initial up estimate and whose Z = 0 is the initial floor plane (see the module doc).

    prior_slopes : the slopes of a trusted up axis in that frame (tilt prior); None: no prior.
    Three rounds of cell levels and a robust plane, each in a window around the last plane.
    Returns None when no cell holds ``min_cell_points`` floor candidates.
    """
    if len(points_g) > config.max_fit_points:  # cell medians need no more: an even stride keeps the coverage
        points_g = points_g[:: int(np.ceil(len(points_g) / config.max_fit_points))]
    h = points_g[:, 2]
    cand = np.abs(h) <= config.window
    if np.count_nonzero(cand) < config.min_cell_points:
        return None
    origin = points_g[cand, :2].min(0)
    plane: Optional[RobustPlane] = None
    window = config.window
    for _ in range(3):
        if plane is not None:
            cand = np.abs(h - (points_g[:, :2] @ [plane.slope_x, plane.slope_y] + plane.offset)) <= window
        lv = cell_levels(points_g[cand, :2], h[cand], origin, config)
        ok = lv.count >= config.min_cell_points
        if not ok.any():
            break
        centres = origin + (lv.ij[ok] + 0.5) * config.cell
        plane = robust_plane(centres, lv.level[ok], prior_slopes, np.tan(np.radians(config.tilt_prior_deg)),
                             config.fit_tilt, weights=lv.count[ok], low_quantile=config.low_quantile)
        window = max(config.max_thickness + config.max_warp, 4.0 * plane.sigma)
    return plane


@dataclass(frozen=True)
class FloorSurface:
    """The floor's height map and removal band over the gravity-frame XY plane.

    origin : (2,) float64 XY of the corner of cell (0, 0); cell : cell edge (m);
    level : (H, W) float64 floor height per cell (about 0; bilinear between cell centres);
    band : (H, W) float64 removal band above the level per cell; default_band : the band outside
    the grid (where the level is 0).
    """

    origin: np.ndarray
    cell: float
    level: np.ndarray
    band: np.ndarray
    default_band: float

    def level_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) float64 floor height at gravity-frame points ``xy`` (N, 2), bilinear, clamped at the
        grid's edge cells; 0 farther than one cell outside the grid."""
        u = (xy - self.origin) / self.cell - 0.5
        shape = np.array(self.level.shape)
        i0 = np.clip(np.floor(u).astype(np.int64), 0, np.maximum(shape - 2, 0))
        t = np.clip(u - i0, 0.0, 1.0)
        i1 = np.minimum(i0 + 1, shape - 1)
        lv = self.level
        v = ((1 - t[:, 0]) * (1 - t[:, 1]) * lv[i0[:, 0], i0[:, 1]] + t[:, 0] * (1 - t[:, 1]) * lv[i1[:, 0], i0[:, 1]]
             + (1 - t[:, 0]) * t[:, 1] * lv[i0[:, 0], i1[:, 1]] + t[:, 0] * t[:, 1] * lv[i1[:, 0], i1[:, 1]])
        far = np.any((u < -1.5) | (u > shape + 0.5), axis=1)
        return np.where(far, 0.0, v)

    def band_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) float64 removal band of the cell holding each of ``xy`` (N, 2)."""
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        inside = np.all((ij >= 0) & (ij < self.band.shape), axis=1)
        out = np.full(len(xy), self.default_band)
        out[inside] = self.band[ij[inside, 0], ij[inside, 1]]
        return out

    def to_json(self) -> Dict[str, Any]:
        return {"origin": np.round(self.origin, 6).tolist(), "cell": float(self.cell),
                "level": np.round(self.level, 5).tolist(), "band": np.round(self.band, 5).tolist(),
                "default_band": float(self.default_band)}

    @classmethod
    def from_json(cls, doc: Dict[str, Any]) -> "FloorSurface":
        level = np.asarray(doc["level"], np.float64)
        band = np.asarray(doc["band"], np.float64)
        if level.ndim != 2 or band.shape != level.shape:
            raise ValueError(f"floor surface level {level.shape} and band {band.shape} must be equal 2-D grids")
        return cls(np.asarray(doc["origin"], np.float64).reshape(2), float(doc["cell"]), level, band,
                   float(doc["default_band"]))

    @classmethod
    def flat(cls, band: float) -> "FloorSurface":
        """The plane z = 0 with one band everywhere."""
        return cls(np.zeros(2), 1.0, np.zeros((1, 1)), np.full((1, 1), band), band)


def _fill(values: np.ndarray, valid: np.ndarray, fallback: float) -> np.ndarray:
    """``values`` (H, W) with invalid cells set to the mean of their valid 8-neighbours, repeated
    until every cell is reached (``fallback`` when no cell is valid)."""
    out = np.where(valid, values, 0.0)
    have = valid.copy()
    if not have.any():
        return np.full(values.shape, fallback)
    while not have.all():
        pv = np.pad(np.where(have, out, 0.0), 1)
        ph = np.pad(have.astype(np.float64), 1)
        s = sum(pv[1 + di:pv.shape[0] - 1 + di, 1 + dj:pv.shape[1] - 1 + dj]
                for di in (-1, 0, 1) for dj in (-1, 0, 1))
        k = sum(ph[1 + di:ph.shape[0] - 1 + di, 1 + dj:ph.shape[1] - 1 + dj]
                for di in (-1, 0, 1) for dj in (-1, 0, 1))
        grow = ~have & (k > 0)
        out[grow] = s[grow] / k[grow]
        have |= grow
    return out


def _window_filter(values: np.ndarray, valid: np.ndarray, radius: int, reduce) -> np.ndarray:
    """``reduce`` (np.nanmin / np.nanmax) over the valid cells of the (2 radius + 1)² window around
    each cell of ``values`` (H, W); NaN where the window holds no valid cell."""
    pv = np.pad(np.where(valid, values, np.nan), radius, constant_values=np.nan)
    h, w = values.shape
    stack = np.stack([pv[radius + di:radius + di + h, radius + dj:radius + dj + w]
                      for di in range(-radius, radius + 1) for dj in range(-radius, radius + 1)])
    out = np.full(values.shape, np.nan)
    some = np.any(np.isfinite(stack), axis=0)
    out[some] = reduce(stack[:, some], axis=0)
    return out


def open_levels(level: np.ndarray, valid: np.ndarray, radius: int) -> np.ndarray:
    """Morphological opening (min, then max, over (2 radius + 1)² cells) of the valid cell levels of
    ``level`` (H, W): raised patches narrower than the window (a pedestal's base disc, a low shelf,
    a mat) are taken down to the floor around them, broad warps stay. NaN at invalid cells."""
    if radius <= 0:
        return np.where(valid, level, np.nan)
    low = _window_filter(level, valid, radius, np.nanmin)
    return np.where(valid, _window_filter(low, valid, radius, np.nanmax), np.nan)


def _cell_depths(xy: np.ndarray, rel: np.ndarray, origin: np.ndarray, config: FloorConfig):
    """Per cell holding points ``xy`` (N, 2) below the surface (``rel`` (N,) < 0): the
    ``band_percentile`` depth below it and the number of points below. ``(ij (C, 2), depth, count)``."""
    below = rel < 0
    if not below.any():
        return np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0, np.int64)
    cells, _, rs, starts, counts = _cell_runs(np.floor((xy[below] - origin) / config.cell).astype(np.int64),
                                              rel[below])
    q = 1.0 - config.band_percentile / 100.0
    return cells, -rs[starts + (q * (counts - 1)).astype(np.int64)], counts


def floor_surface(points_g: np.ndarray, config: FloorConfig = FloorConfig(),
                  fixed_band: Optional[float] = None) -> FloorSurface:
    """The floor's height map and band from ``points_g`` (N, 3, gravity frame, floor plane at 0).

    Levels per cell (:func:`cell_levels`) with a layer of twice the floor's overall thickness (so
    a low object just above the slab stays out), limited to ``max_warp``, without the cells raised
    above the opened map (:func:`open_levels`), filled in from the neighbours; the band per cell from the depths below the
    surface (``band_factor`` x their ``band_percentile``). fixed_band : one band everywhere instead
    of the measured thickness.
    """
    cand = points_g[np.abs(points_g[:, 2]) <= config.window]
    if len(cand) < config.min_cell_points:
        return FloorSurface.flat(config.min_band if fixed_band is None else fixed_band)
    origin = cand[:, :2].min(0)
    first = cell_levels(cand[:, :2], cand[:, 2], origin, config)
    ok = first.count >= config.min_cell_points
    thickness = float(np.median(first.depth[ok])) if ok.any() else config.min_band
    lv = cell_levels(cand[:, :2], cand[:, 2], origin, config,
                     layer=float(np.clip(2.0 * thickness, config.min_band, config.max_thickness)))
    shape = tuple(lv.ij.max(0) + 1)
    ok = (lv.count >= config.min_cell_points) & (np.abs(lv.level) <= config.max_warp)
    level = np.zeros(shape)
    valid = np.zeros(shape, bool)
    level[lv.ij[ok, 0], lv.ij[ok, 1]] = lv.level[ok]
    valid[lv.ij[ok, 0], lv.ij[ok, 1]] = True
    if not valid.any():
        level = np.zeros(shape)
    else:
        # a cell standing above the opened map is an object's low surface: its level comes from around it
        raised = level - open_levels(level, valid, config.warp_radius) > config.raised_tolerance
        valid &= ~raised
        level = _fill(level, valid, 0.0)
    surface = FloorSurface(origin, config.cell, level, np.zeros(shape), config.min_band)
    if fixed_band is not None:
        return replace(surface, band=np.full(shape, float(fixed_band)), default_band=float(fixed_band))
    ij, depth, count = _cell_depths(cand[:, :2], cand[:, 2] - surface.level_at(cand[:, :2]), origin, config)
    keep = (count >= config.min_cell_points // 2) & np.all(ij < shape, axis=1)
    depth = np.clip(config.band_factor * depth[keep], config.min_band, config.max_band)
    default = float(np.median(depth)) if len(depth) else config.min_band
    band = np.full(shape, default)
    band[ij[keep, 0], ij[keep, 1]] = depth
    return replace(surface, band=band, default_band=default)


def floor_mask(points_g: np.ndarray, surface: FloorSurface, config: FloorConfig = FloorConfig(),
               exclude: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: the points of ``points_g`` (N, 3, gravity frame) that are floor: at most the band
    above the floor surface, except band points whose column continues upward into an object (see
    the module doc). ``exclude`` (N,) bool: points that cannot carry a column (walls, ceiling)."""
    xy = points_g[:, :2]
    rel = points_g[:, 2] - surface.level_at(xy)
    band = surface.band_at(xy)
    drop = rel <= band
    if not config.columns or not drop.any():
        return drop
    col = (rel >= band + config.column_gap) & (rel <= band + config.column_height)
    if exclude is not None:
        col &= ~exclude
    layer = np.flatnonzero(drop & (rel >= -band))
    if np.count_nonzero(col) < config.column_min_points or not len(layer):
        return drop
    tree = cKDTree(xy[col])
    k = config.column_min_points
    dist, _ = tree.query(xy[layer], k=k, distance_upper_bound=config.column_radius)
    kth = dist if k == 1 else dist[:, -1]
    saved = layer[np.isfinite(kth)]
    if config.flat_normal_z < 1.0 and len(saved):
        # a saved point on a horizontal patch is bare floor beside (or under) an object
        near = np.flatnonzero(rel <= band + config.normal_radius)  # the neighbourhoods lie in the band's reach
        pos = np.searchsorted(near, saved)
        nz = np.abs(local_normals(points_g[near], pos, config.normal_radius, config.normal_neighbours)[:, 2])
        saved = saved[nz <= config.flat_normal_z]
    drop[saved] = False
    return drop


def local_normals(points: np.ndarray, index: np.ndarray, radius: float, k: int) -> np.ndarray:
    """(M, 3) unit normals (PCA of up to ``k`` neighbours within ``radius``) of ``points[index]``
    among ``points`` (N, 3); (0, 0, 1) where fewer than 3 neighbours are found."""
    tree = cKDTree(points)
    dist, nb = tree.query(points[index], k=min(k, len(points)), distance_upper_bound=radius)
    dist, nb = dist.reshape(len(index), -1), nb.reshape(len(index), -1)
    ok = np.isfinite(dist)
    nbp = points[np.where(ok, nb, 0)]
    w = ok[..., None].astype(np.float64)
    cnt = ok.sum(1)
    mean = (nbp * w).sum(1) / np.maximum(cnt, 1)[:, None]
    d = (nbp - mean[:, None]) * w
    cov = np.einsum("mki,mkj->mij", d, d)
    _, vec = np.linalg.eigh(cov)
    normals = vec[:, :, 0]
    normals[cnt < 3] = (0.0, 0.0, 1.0)
    return normals
