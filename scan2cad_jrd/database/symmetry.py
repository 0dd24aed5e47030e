"""Bilateral symmetry test of a source across the plane x = x0 (x0 = 0 in the canonical frame).

The model's surface samples are mirrored across the plane and their exact distances to the model's
surface are measured (:func:`scan2cad_jrd.geometry.surface.point_mesh_distance`, Open3D ray casting). Mirror symmetry makes the other direction
(surface to mirrored surface) the same number, so this one-sided test equals the two-sided
chamfer: ``chamfer = 2 * mean(d^2)``. The model is symmetric when the RMS distance
``sqrt(mean(d^2))`` is below ``tolerance`` (model units).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from scan2cad_jrd.geometry.surface import point_mesh_distance


class SymmetryCheck(NamedTuple):
    """plane : (4,) float64 ``(1, 0, 0, x0)`` or None; rms : RMS mirrored-sample-to-surface distance;
    chamfer : the two-sided chamfer it equals (squared distances, mean per direction, summed)."""

    plane: Optional[np.ndarray]
    rms: float
    chamfer: float


def mirror_x(points: np.ndarray, x0: float = 0.0) -> np.ndarray:
    """points: (N, 3) -> (N, 3) mirrored across the plane x = x0."""
    out = np.array(points, np.float64, copy=True)
    out[:, 0] = 2.0 * x0 - out[:, 0]
    return out


def check_x_symmetry(
    vertices: np.ndarray, faces: np.ndarray, samples: np.ndarray, *, tolerance: float, x0: float = 0.0
) -> SymmetryCheck:
    """Test the mesh ``(vertices (V, 3), faces (F, 3))`` for mirror symmetry across x = x0 using its
    surface ``samples`` ((S, 3))."""
    d = point_mesh_distance(mirror_x(samples, x0), vertices, faces)
    msq = float(np.mean(d**2))
    rms = float(np.sqrt(msq))
    plane = np.array([1.0, 0.0, 0.0, x0]) if rms <= tolerance else None
    return SymmetryCheck(plane, rms, 2.0 * msq)
