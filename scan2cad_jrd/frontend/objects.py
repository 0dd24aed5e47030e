"""Per-object canonicalisation and its inverse back to the scan frame.

The chain from the original scan frame to an object's canonical frame is::

    canonical = N · Y · G · p_scan

with ``G`` the scan's gravity frame (``SupportResult.gravity_from_input``, possibly preceded by a unit
scale), ``Y`` a turn about +Z by the object's yaw around its bounding-box centre, and ``N`` the ONE
shared normalisation of :mod:`scan2cad_jrd.geometry.canonical`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from scan2cad_jrd.geometry.canonical import Normalization, fit_normalization
from scan2cad_jrd.geometry.transforms import apply_transform, rotation_z
from scan2cad_jrd.structures._checks import as_array


def yaw_about_center(points: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) float64 turn by ``yaw`` radians about the +Z axis through the XY bounding-box centre of
    ``points`` (N, 3)."""
    lo, hi = points[:, :2].min(0), points[:, :2].max(0)
    c = np.r_[(lo + hi) / 2.0, 0.0]
    m = np.eye(4)
    m[:3, :3] = rotation_z(yaw)
    m[:3, 3] = c - m[:3, :3] @ c
    return m


@dataclass(frozen=True)
class CanonicalObject:
    """One scanned object in the model's canonical frame.

    points_canonical : (N, 3) float64 canonical points (bounding box centred at 0, diagonal 1).
    normalization : the shared normalisation applied after gravity and yaw.
    world_from_canonical : (4, 4) float64 similarity, canonical -> original scan frame.
    canonical_from_world : (4, 4) float64 its inverse.
    gravity_from_world : (4, 4) float64 the scan-to-gravity part of the chain (incl. any unit scale).
    yaw : radians turned about +Z (around the object's centre) after gravity alignment.
    instance_index : (N,) int64 indices of the object's points in the original scan cloud, or None.
    """

    points_canonical: np.ndarray
    normalization: Normalization
    world_from_canonical: np.ndarray
    canonical_from_world: np.ndarray
    gravity_from_world: np.ndarray
    yaw: float = 0.0
    instance_index: Optional[np.ndarray] = None

    def to_world(self, points_canonical: np.ndarray) -> np.ndarray:
        """(N, 3) canonical points -> (N, 3) float64 in the original scan frame."""
        return apply_transform(self.world_from_canonical, as_array("points_canonical", points_canonical, np.float64, (None, 3)))

    def to_canonical(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) scan-frame points -> (N, 3) float64 canonical."""
        return apply_transform(self.canonical_from_world, as_array("points_world", points_world, np.float64, (None, 3)))

    def points_world(self) -> np.ndarray:
        """(N, 3) float64 the object's points back in the scan frame."""
        return self.to_world(self.points_canonical)


def canonicalize(points: np.ndarray, gravity_from_world: Optional[np.ndarray] = None, yaw: float = 0.0,
                 instance_index: Optional[np.ndarray] = None) -> CanonicalObject:
    """Canonicalise one object's points.

    points : (N, 3) scan-frame points (N >= 1, not all coincident).
    gravity_from_world : (4, 4) similarity from the scan frame to the gravity frame (Z up, floor at
        0); identity when the points are already gravity-aligned.
    yaw : radians to turn the object about +Z around its XY bounding-box centre.
    instance_index : (N,) int64 indices of the points in the scan cloud, carried along.
    """
    pts = as_array("points", points, np.float64, (None, 3))
    g = np.eye(4) if gravity_from_world is None else as_array("gravity_from_world", gravity_from_world, np.float64, (4, 4))
    if abs(np.linalg.det(g[:3, :3])) < 1e-12:
        raise ValueError("gravity_from_world must be invertible (its 3x3 block has determinant ~0)")
    if instance_index is not None:
        instance_index = as_array("instance_index", instance_index, np.int64, (len(pts),))
    p_g = apply_transform(g, pts)
    y = yaw_about_center(p_g, yaw) if len(p_g) else np.eye(4)
    p_y = apply_transform(y, p_g)
    norm = fit_normalization(p_y)
    canonical_from_world = norm.canonical_from_world @ y @ g
    world_from_canonical = np.linalg.inv(g) @ np.linalg.inv(y) @ norm.world_from_canonical
    return CanonicalObject(norm.apply(p_y), norm, world_from_canonical, canonical_from_world, g, float(yaw),
                           instance_index)


def recanonicalize(obj: CanonicalObject, yaw: float) -> CanonicalObject:
    """The same object canonicalised with another ``yaw`` (radians, absolute, not added)."""
    return canonicalize(obj.points_world(), obj.gravity_from_world, yaw, obj.instance_index)


def uncanonicalize(obj: CanonicalObject, points_canonical: np.ndarray) -> np.ndarray:
    """(N, 3) canonical points (e.g. a deformed CAD model's samples) -> (N, 3) float64 scan frame."""
    return obj.to_world(points_canonical)
