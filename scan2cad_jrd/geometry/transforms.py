"""Rotations about +Z (yaw) and 4x4 transforms applied to points: the one implementation of each.

The rotation matrices come from :class:`scipy.spatial.transform.Rotation` (``from_euler("z", ...)``,
right-handed, counter-clockwise seen from above). Its matrices are built from a unit quaternion, so
they differ from ``[[cos, -sin], [sin, cos]]`` written by hand by at most one float64 rounding step
(2.2e-16), e.g. ``rotation_z(pi / 2)[0, 0]`` is 2.2e-16 rather than 6.1e-17.

A 4x4 matrix acts on row points as ``p @ M[:3, :3].T + M[:3, 3]`` (the project's ``a_from_b`` naming:
``apply_transform(world_from_object, points_object)`` gives world points).
"""
from __future__ import annotations

from typing import Sequence, Union

import numpy as np
from scipy.spatial.transform import Rotation

ArrayLike = Union[float, Sequence[float], np.ndarray]


def rotation_z(yaw: ArrayLike) -> np.ndarray:
    """Rotation by ``yaw`` radians about +Z: (3, 3) float64 for a scalar, (..., 3, 3) for angles (...)."""
    a = np.asarray(yaw, np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"yaw must be finite, got {a.tolist()}")
    return Rotation.from_euler("z", a.reshape(-1, 1)).as_matrix().reshape(a.shape + (3, 3))


def yaw_transform(yaw: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0), scale: ArrayLike = 1.0) -> np.ndarray:
    """4x4 float64 ``T(translation) · scale · R_z(yaw)``; batched over the leading dimensions of
    ``yaw`` (...) with ``translation`` (..., 3) and ``scale`` (...) broadcast against it."""
    r = rotation_z(yaw)
    lead = r.shape[:-2]
    s = np.broadcast_to(np.asarray(scale, np.float64), lead)
    t = np.broadcast_to(np.asarray(translation, np.float64), lead + (3,))
    m = np.zeros(lead + (4, 4))
    m[..., :3, :3] = s[..., None, None] * r
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` (..., N, 3) mapped by the 4x4 ``matrix`` ((4, 4), or (..., 4, 4) matching the
    points' leading dimensions) -> (..., N, 3) float64."""
    m = np.asarray(matrix, np.float64)
    if m.ndim < 2 or m.shape[-2:] != (4, 4):
        raise ValueError(f"matrix must have shape (4, 4) or (..., 4, 4), got {m.shape}")
    p = np.asarray(points, np.float64)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (..., N, 3), got {p.shape}")
    return p @ np.swapaxes(m[..., :3, :3], -1, -2) + m[..., None, :3, 3]
