"""The ONE object normalisation shared by training and the scan front-end.

An object's canonical frame is centred on the centre of its axis-aligned bounding box and scaled so
that the box diagonal has length 1. Sources in the database, complete training targets, partial
training scans and scanned objects at inference all go through :func:`normalize_points`, so the
model always sees points the same way. A batch of clouds (B, N, 3) is normalised cloud by cloud in
one vectorised pass (the same arithmetic, so each cloud gets exactly what it would get alone).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple, Union

import numpy as np


@dataclass(frozen=True)
class Normalization:
    """``canonical = (world - center) / scale``.

    center : (3,) float64 bounding-box centre in the input frame; scale : bounding-box diagonal (> 0).
    For a batch of B clouds (from :func:`fit_normalization` on (B, N, 3)): center (B, 3) and scale
    (B,) float64, and :meth:`apply` / :meth:`invert` take (B, N, 3); the 4x4 matrices are single-cloud.
    """

    center: np.ndarray
    scale: Union[float, np.ndarray]

    @property
    def canonical_from_world(self) -> np.ndarray:
        """(4, 4) float64 similarity mapping input-frame points to canonical ones."""
        m = np.eye(4)
        m[:3, :3] /= self.scale
        m[:3, 3] = -np.asarray(self.center) / self.scale
        return m

    @property
    def world_from_canonical(self) -> np.ndarray:
        """(4, 4) float64 inverse of :attr:`canonical_from_world`."""
        m = np.eye(4) * self.scale
        m[3, 3] = 1.0
        m[:3, 3] = self.center
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) (batch: (B, N, 3)) in the input frame -> the same shape, canonical, float64."""
        center, scale = self._broadcast()
        return (np.asarray(points, np.float64) - center) / scale

    def invert(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) (batch: (B, N, 3)) canonical -> the same shape in the input frame, float64."""
        center, scale = self._broadcast()
        return np.asarray(points, np.float64) * scale + center

    def _broadcast(self) -> Tuple[np.ndarray, np.ndarray]:
        """center (..., 1, 3) and scale (..., 1, 1), broadcasting against points (..., N, 3)."""
        center = np.asarray(self.center, np.float64)
        return center[..., None, :], np.asarray(self.scale, np.float64)[..., None, None]


def fit_normalization(points: np.ndarray, min_extent: float = 1e-9) -> Normalization:
    """Compute the canonical normalisation of ``points`` ((N, 3), N >= 1), or of each cloud of a
    batch ((B, N, 3): center (B, 3), scale (B,)).

    Raises ValueError when the points are not finite or a cloud's points all coincide (diagonal <
    ``min_extent``).
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (B, N, 3), got {pts.shape}")
    if pts.shape[-2] == 0:
        raise ValueError(f"cannot normalise an empty point set (shape {pts.shape})")
    lo, hi = pts.min(-2), pts.max(-2)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"points contains NaN or inf values (shape {pts.shape})")
    diag = np.linalg.norm(hi - lo, axis=-1)
    if np.any(diag < min_extent):
        raise ValueError(f"cannot normalise points that all coincide (bounding-box diagonal {diag.min():g})")
    return Normalization(center=(lo + hi) / 2.0, scale=float(diag) if pts.ndim == 2 else diag)


def normalize_points(points: np.ndarray):
    """Return ``(canonical_points, Normalization)`` for ``points`` (N, 3) or a batch (B, N, 3)
    (canonical points of the same shape, float64)."""
    norm = fit_normalization(points)
    return norm.apply(points), norm
