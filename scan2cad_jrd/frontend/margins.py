"""Removal bands that follow the measured noise of a surface.

Depth noise grows with range (a Kinect-like sensor: about 2 mm at 1 m, 3 cm at 5 m), so one fixed
band either leaves far floor behind as clutter or eats the bottoms of near objects. A wall's band is
set from its residuals; the floor's (with ``robust_floor`` off) per cell of the gravity-frame XY
plane from the robust spread of the heights there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scan2cad_jrd.frontend.floor import FloorSurface


@dataclass(frozen=True)
class MarginConfig:
    """threshold : the smallest band (m); sigmas : band in robust standard deviations;
    max_factor : the largest band in thresholds; cell : XY cell edge (m)."""

    threshold: float = 0.02
    sigmas: float = 2.5
    max_factor: float = 4.0
    cell: float = 0.5


def robust_sigma(residuals: np.ndarray) -> float:
    """1.4826 x the median absolute residual (the residuals are about a known zero)."""
    return 1.4826 * float(np.median(np.abs(residuals))) if len(residuals) else 0.0


def floor_margin_grid(points_g: np.ndarray, config: MarginConfig, min_points: int = 30) -> FloorSurface:
    """Per-cell floor removal band from the heights of ``points_g`` (N, 3, gravity frame, floor at 0).

    Candidates are the points within ``max_factor`` thresholds of the floor; each cell with
    ``min_points`` of them gets ``sigmas`` robust sigmas of their heights, clipped to
    [threshold, max_factor x threshold]; other cells get the global value. The floor is flat (level
    0): this is the band of ``SupportConfig(robust_floor=False)``; the robust floor measures its
    band in :func:`~scan2cad_jrd.frontend.floor.floor_surface`.
    """
    thr = config.threshold
    hi = config.max_factor * thr
    cand = points_g[np.abs(points_g[:, 2]) <= hi]
    glob = float(np.clip(config.sigmas * robust_sigma(cand[:, 2]), thr, hi)) if len(cand) else thr
    if len(cand) == 0:
        return FloorSurface.flat(glob)
    origin = cand[:, :2].min(0)
    ij = np.floor((cand[:, :2] - origin) / config.cell).astype(np.int64)
    shape = tuple(ij.max(0) + 1)
    key = ij[:, 0] * shape[1] + ij[:, 1]
    # Median |height| per cell without a Python loop: sort by (cell, |h|) and take each run's middle.
    ah = np.abs(cand[:, 2])
    order = np.lexsort((ah, key))
    k_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(k_sorted)])
    med = ah[order][starts + counts // 2]
    vals = np.full(shape[0] * shape[1], glob)
    ok = counts >= min_points
    vals[k_sorted[starts[ok]]] = np.clip(config.sigmas * 1.4826 * med[ok], thr, hi)
    return FloorSurface(origin, config.cell, np.zeros(shape), vals.reshape(shape), glob)


def band_from_residuals(residuals: np.ndarray, config: MarginConfig) -> float:
    """A surface's removal band from its signed residuals (those within ``max_factor`` thresholds)."""
    hi = config.max_factor * config.threshold
    r = residuals[np.abs(residuals) <= hi]
    return float(np.clip(config.sigmas * robust_sigma(r), config.threshold, hi))
