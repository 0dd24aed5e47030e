"""The minimum-area rectangle of a footprint (rotating calipers on the convex hull).

An object's footprint (its XY points, Z up) is enclosed by a rectangle of least area; one of the
rectangle's sides lies on an edge of the points' convex hull (Freeman & Shapira 1975), so the
rectangle is the least-area bounding box over the hull's edge directions
(:func:`min_area_rectangle`).

As a yaw hypothesis (:func:`footprint_angle`) it must hold for partial views: a one-sided view
(one face: a thin hull) gives the face's direction, but the hull of an L-shaped view (two sides of
a box) is a right triangle, whose least-area rectangles tie exactly between the legs' direction
and the hypotenuse's (both have the area of the legs' product), so noise decides. The footprint
angle therefore takes, among the hull-edge directions whose rectangle is within ``area_slack`` of
the least area, the one whose rectangle's sides carry the most points (within ``support`` of the
rectangle's diagonal from a side): the legs of an L lie on the sides of their rectangle, not on
those of the hypotenuse's.

Why not OpenCV's ``cv2.minAreaRect``: it returns the single least-area rectangle, and which of two
tied rectangles it returns is decided by noise; the tie-break above needs the rectangle of every
hull-edge direction, which is a few batched numpy lines over scipy's ``ConvexHull``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, QhullError


class Rectangle(NamedTuple):
    """angle : radians in [0, π/2), the direction of the rectangle's first side (its second is a
    quarter turn on); center : (2,) float64; extents : (2,) float64 side lengths along the first and
    the second side; area : float."""

    angle: float
    center: np.ndarray
    extents: np.ndarray
    area: float


def _boxes(points: np.ndarray, angles: np.ndarray):
    """Bounding boxes of ``points`` (V, 2) in frames turned by ``angles`` (E,): lo, hi (E, 2)."""
    c, s = np.cos(angles), np.sin(angles)
    u = points[None, :, 0] * c[:, None] + points[None, :, 1] * s[:, None]  # along the side
    v = -points[None, :, 0] * s[:, None] + points[None, :, 1] * c[:, None]  # across it
    lo = np.stack([u.min(1), v.min(1)], -1)
    hi = np.stack([u.max(1), v.max(1)], -1)
    return lo, hi


def _checked(xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError(f"xy must have shape (N, 2) with N >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("xy must be finite")
    return pts


def _hull_angles(pts: np.ndarray):
    """(hull points (V, 2), candidate angles (E,) in [0, π/2)): the hull's edge directions, or the
    principal direction of a degenerate (collinear, < 3 distinct points) footprint."""
    try:
        hull = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        _, _, vt = np.linalg.svd(pts - pts.mean(0), full_matrices=False)
        return pts, np.array([math.atan2(vt[0, 1], vt[0, 0]) % (math.pi / 2)])
    edges = np.roll(hull, -1, axis=0) - hull
    return hull, np.mod(np.arctan2(edges[:, 1], edges[:, 0]), math.pi / 2)


def footprint_angle(xy: np.ndarray, area_slack: float = 0.1, support: float = 0.02, max_points: int = 2000,
                    seed: int = 0) -> float:
    """Radians in [0, π/2): the direction of the sides of a footprint ``xy`` (N, 2) (see the module
    docstring): among the hull-edge directions whose bounding rectangle's area is at most
    ``1 + area_slack`` times the least, the one whose sides carry the largest share of the points
    (at most ``max_points``, a seeded subset, within ``support`` times the rectangle's diagonal of a
    side); ties go to the smaller area."""
    pts = _checked(xy)
    hull, angles = _hull_angles(pts)
    lo, hi = _boxes(hull, angles)
    ext = hi - lo
    area = ext[:, 0] * ext[:, 1]
    near = np.flatnonzero(area <= area.min() * (1 + area_slack) + 1e-15)
    sub = pts
    if len(pts) > max_points:
        sub = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    a = angles[near]
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    u = sub[None, :, 0] * c + sub[None, :, 1] * s
    v = -sub[None, :, 0] * s + sub[None, :, 1] * c
    gap = np.minimum(np.minimum(u - lo[near, :1], hi[near, :1] - u), np.minimum(v - lo[near, 1:], hi[near, 1:] - v))
    tol = support * np.linalg.norm(ext[near], axis=1)
    share = (gap <= tol[:, None]).mean(1)
    best = near[np.lexsort((area[near], -share))[0]]
    return float(angles[best]) if angles[best] < math.pi / 2 else 0.0


def min_area_rectangle(xy: np.ndarray) -> Rectangle:
    """The least-area rectangle enclosing ``xy`` (N, 2) (N >= 1, finite). Degenerate footprints
    (fewer than 3 distinct points, or all collinear) get the rectangle along their principal
    direction (zero width). ValueError for an empty or non-finite input."""
    pts = _checked(xy)
    hull, angles = _hull_angles(pts)
    lo, hi = _boxes(hull, angles)
    ext = hi - lo
    areas = ext[:, 0] * ext[:, 1]
    best = int(np.argmin(areas))
    a = float(angles[best])
    mid = (lo[best] + hi[best]) / 2
    c, s = math.cos(a), math.sin(a)
    center = np.array([mid[0] * c - mid[1] * s, mid[0] * s + mid[1] * c])
    angle = a if a < math.pi / 2 else 0.0
    return Rectangle(angle, center, ext[best].copy(), float(areas[best]))


def principal_extents(xy: np.ndarray) -> tuple:
    """(minor, major) extents (floats) of ``xy`` (K, 2) along its principal axes (0, 0 for fewer
    than 3 points): a cheap footprint width and length, not the minimum-area rectangle's."""
    xy = np.asarray(xy, np.float64)
    if len(xy) < 3:
        return 0.0, 0.0
    centred = xy - xy.mean(0)
    _, vecs = np.linalg.eigh(centred.T @ centred)  # ascending: column 0 is the minor axis
    along = centred @ vecs
    return float(np.ptp(along[:, 0])), float(np.ptp(along[:, 1]))


__all__ = ["Rectangle", "min_area_rectangle", "footprint_angle", "principal_extents"]
