"""The scanned object a :class:`~scan2cad_jrd.models.fitting.Fitter` fits: its points in the scan
frame, its canonical frame at yaw 0 and what is known about where it stands and who saw it
(:class:`FitObject`), and :func:`as_fit_objects` for the bare (K, 3) arrays the fitting API also
takes."""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Union

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.objects import canonicalize
from scan2cad_jrd.structures._checks import as_array


@dataclass(frozen=True, eq=False)
class FitObject:
    """One scanned object.

    points : (K, 3) float64 its points in the scan frame (K >= 3, finite);
    world_from_object : (4, 4) float64 its canonical frame at yaw 0 → scan frame (gravity-aligned,
        see :meth:`from_points`);
    instance : its id (seeds its own resampling stream, so an object's fit does not depend on the others);
    category : a category hint (retrieval is restricted to that category's sources when the
        database has it and ``use_category_hints`` is set), or None;
    gravity_from_world : (4, 4) float64 scan frame → gravity frame (Z up, **metres**, the floor at
        z = 0), or None when unknown (then the test-time fit has no support term and the confidence
        no size plausibility);
    support_height : z of the surface the object stands on in the gravity frame (0: the floor;
        a per-object support height, e.g. a table top, plugs in here), or None: it stands on
        nothing known;
    viewpoints : (V, 3) float64 the sensor positions that saw the object, scan frame, or None
        (then no free-space term, unless ``TestTimeFitConfig.viewpoint_hint`` asks for a guess);
    point_views : (K,) int64 the viewpoint (row of ``viewpoints``) that saw each point, or None;
    metric : False when ``gravity_from_world`` is in relative units (a scale-free photo
        reconstruction): the support term still applies, the size plausibility does not.
    """

    points: np.ndarray
    world_from_object: np.ndarray
    instance: int = 0
    category: Optional[str] = None
    gravity_from_world: Optional[np.ndarray] = None
    support_height: Optional[float] = 0.0
    viewpoints: Optional[np.ndarray] = None
    point_views: Optional[np.ndarray] = None
    metric: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", _object_points(self.points, self.instance))
        object.__setattr__(self, "world_from_object", as_array("world_from_object", self.world_from_object,
                                                               np.float64, (4, 4)))
        try:
            if self.gravity_from_world is not None:
                object.__setattr__(self, "gravity_from_world", as_array("gravity_from_world", self.gravity_from_world,
                                                                        np.float64, (4, 4)))
            if self.viewpoints is not None:
                v = as_array("viewpoints", self.viewpoints, np.float64, (None, 3))
                if len(v) == 0:
                    raise ValueError("viewpoints must hold at least one position, got shape (0, 3)")
                object.__setattr__(self, "viewpoints", v)
            if self.point_views is not None:
                if self.viewpoints is None:
                    raise ValueError("point_views needs viewpoints")
                pv = as_array("point_views", self.point_views, np.int64, (len(self.points),))
                if len(pv) and (pv.min() < 0 or pv.max() >= len(self.viewpoints)):
                    raise ValueError(f"point_views must lie in 0..{len(self.viewpoints) - 1}")
                object.__setattr__(self, "point_views", pv)
            if self.support_height is not None and not np.isfinite(self.support_height):
                raise ValueError(f"support_height must be finite, got {self.support_height}")
        except ValueError as e:
            raise InputError(f"object {self.instance}: {e}") from e

    @classmethod
    def from_points(cls, points: np.ndarray, gravity_from_scan: Optional[np.ndarray] = None, instance: int = 0,
                    category: Optional[str] = None, **views) -> "FitObject":
        """The object of ``points`` (K, 3, scan frame) with its canonical frame at yaw 0;
        ``gravity_from_scan`` (4, 4): scan → gravity frame (Z up, metres, floor at 0; default
        identity for the canonical frame, and then no support term or size check: the scan's Z is
        up but its floor and units are unknown). ``views``: ``viewpoints``, ``point_views``,
        ``support_height`` as in the class."""
        pts = _object_points(points, instance)
        try:
            obj = canonicalize(pts, gravity_from_scan, 0.0)
        except ValueError as e:  # all points coincide
            raise InputError(f"object {instance}: {e}") from e
        return cls(pts, obj.world_from_canonical, int(instance), category, gravity_from_scan, **views)

    def canonical_points(self, world_from_object: Optional[np.ndarray] = None) -> np.ndarray:
        """(K, 3) float64 the points in the object frame ``world_from_object`` (default its own)."""
        m = np.linalg.inv(np.asarray(self.world_from_object if world_from_object is None else world_from_object,
                                     np.float64))
        return self.points @ m[:3, :3].T + m[:3, 3]


ObjectLike = Union[FitObject, np.ndarray]


def _object_points(points: np.ndarray, instance: int) -> np.ndarray:
    """(K, 3) float64 validated object points (InputError: not (K, 3), not finite, fewer than 3)."""
    try:
        pts = as_array("points", points, np.float64, (None, 3))
    except ValueError as e:
        raise InputError(f"object {instance}: {e}") from e
    if len(pts) < 3:
        raise InputError(f"object {instance}: an object needs at least 3 points, got {len(pts)}")
    return pts


def as_fit_objects(objects: Sequence[ObjectLike]) -> List[FitObject]:
    """:class:`FitObject` s of ``objects`` (a bare (K, 3) array becomes :meth:`FitObject.from_points`
    with identity gravity and its list position as instance)."""
    return [o if isinstance(o, FitObject) else FitObject.from_points(o, instance=i) for i, o in enumerate(objects)]


__all__ = ["FitObject", "ObjectLike", "as_fit_objects"]
