"""Objects stand on their support: the height each object stands on, and snapping a fit onto it.

The support stage knows the floor (its warped height map, :class:`~.floor.FloorSurface`) and the
horizontal planes above it (table tops, beds, seats: ``SupportResult.table_planes``). An object's
support is the highest of those surfaces that lies under its footprint and no higher than its bottom
(plus a tolerance): a mug stands on the table top, a table whose pedestal the scan lost still stands
on the floor. :func:`object_support` measures it per object; the fitting stage then moves a fitted
model down (or up) onto it with :func:`snap_to_support` when the gap is small enough to be a fitting
error rather than something the scan shows (a wall cabinet).

Heights are in the gravity frame of the support stage (Z up, metres, the floor plane at Z = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, NamedTuple, Optional, Tuple

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.floor import FloorSurface
from scan2cad_jrd.frontend.support import SupportResult
from scan2cad_jrd.structures import ObjectResult
from scan2cad_jrd.structures._checks import as_array

SUPPORT_KINDS = ("floor", "table", "none")


@dataclass(frozen=True)
class SupportTop:
    """A horizontal support surface above the floor (a table top).

    z : its height (gravity frame); origin (2,) and cell : the XY grid of its occupancy;
    cells : (K, 2) int64 occupied cells (where its inliers lie).
    """

    z: float
    origin: np.ndarray
    cell: float
    cells: np.ndarray

    def covers(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: ``xy`` (N, 2) lies over an occupied cell or one of its 8 neighbours."""
        if not len(self.cells) or not len(xy):
            return np.zeros(len(xy), bool)
        lo = self.cells.min(0) - 1
        shape = self.cells.max(0) - lo + 2
        occ = np.zeros(shape, bool)
        occ[self.cells[:, 0] - lo[0], self.cells[:, 1] - lo[1]] = True
        pad = np.pad(occ, 1)
        grown = np.zeros(shape, bool)
        for di in (0, 1, 2):
            for dj in (0, 1, 2):
                grown |= pad[di:di + shape[0], dj:dj + shape[1]]
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64) - lo
        inside = np.all((ij >= 0) & (ij < shape), axis=1)
        out = np.zeros(len(xy), bool)
        out[inside] = grown[ij[inside, 0], ij[inside, 1]]
        return out

    def to_json(self) -> Dict[str, Any]:
        return {"z": round(float(self.z), 6), "origin": np.round(self.origin, 6).tolist(), "cell": float(self.cell),
                "cells": self.cells.astype(np.int64).tolist()}

    @classmethod
    def from_json(cls, doc: Dict[str, Any]) -> "SupportTop":
        cells = np.asarray(doc["cells"], np.int64).reshape(-1, 2)
        return cls(float(doc["z"]), np.asarray(doc["origin"], np.float64).reshape(2), float(doc["cell"]), cells)

    @classmethod
    def from_points(cls, points_g: np.ndarray, cell: float = 0.1) -> "SupportTop":
        """The top through ``points_g`` (K, 3, gravity frame, K >= 1): median height, occupied cells."""
        pts = as_array("points_g", points_g, np.float64, (None, 3))
        if not len(pts):
            raise InputError("a support top needs at least one point")
        origin = np.floor(pts[:, :2].min(0) / cell) * cell
        cells = np.unique(np.floor((pts[:, :2] - origin) / cell).astype(np.int64), axis=0)
        return cls(float(np.median(pts[:, 2])), origin, float(cell), cells)


@dataclass(frozen=True)
class SupportSurfaces:
    """What objects can stand on: ``floor`` (the support plane's height map, None when the scan
    has none), its kind (``"floor"``, or ``"table"`` for a table-top scan whose support is the table)
    and the ``tops`` above it."""

    floor: Optional[FloorSurface]
    floor_kind: str = "floor"
    tops: Tuple[SupportTop, ...] = ()

    def to_json(self) -> Dict[str, Any]:
        return {"floor": None if self.floor is None else self.floor.to_json(), "floor_kind": self.floor_kind,
                "tops": [t.to_json() for t in self.tops]}

    @classmethod
    def from_json(cls, doc: Dict[str, Any]) -> "SupportSurfaces":
        floor = doc.get("floor")
        kind = str(doc.get("floor_kind", "floor"))
        if kind not in SUPPORT_KINDS:
            raise ValueError(f"floor_kind must be one of {SUPPORT_KINDS}, got {kind!r}")
        return cls(None if floor is None else FloorSurface.from_json(floor), kind,
                   tuple(SupportTop.from_json(t) for t in doc.get("tops", [])))


def support_surfaces(result: SupportResult, points: np.ndarray, cell: float = 0.1) -> SupportSurfaces:
    """The support surfaces of a :class:`~.support.SupportResult` found on ``points`` (N, 3, input
    frame: the same cloud), in its gravity frame."""
    g = result.gravity_from_input
    floor = result.floor_surface
    if result.floor_plane is not None and floor is None:
        floor = FloorSurface.flat(result.floor_band + result.distance_threshold)
    tops = []
    for idx in result.table_indices:
        if len(idx):
            tops.append(SupportTop.from_points(points[idx] @ g[:3, :3].T + g[:3, 3], cell))
    kind = "none" if result.floor_plane is None else ("table" if result.support_kind == "table" else "floor")
    return SupportSurfaces(floor, kind, tuple(tops))


class ObjectSupport(NamedTuple):
    """kind : "floor", "table" or "none"; z : the support height (gravity frame; NaN for "none");
    gap : the object's bottom minus ``z`` (NaN for "none")."""

    kind: str
    z: float
    gap: float


def object_support(points_g: np.ndarray, surfaces: SupportSurfaces, tolerance: float = 0.02,
                   bottom_rank: int = 5, footprint_height: float = 0.05) -> ObjectSupport:
    """The surface the object with points ``points_g`` (N, 3, gravity frame) stands on.

    Its bottom is its ``bottom_rank``-th lowest height (a few stray points below do not count; a
    table's legs are a small share of its points, so no percentile); its footprint the XY of its
    points within ``footprint_height`` of the bottom. Candidates: the floor under the footprint
    (median level), and every top at most ``tolerance`` above the bottom (noise) that covers at
    least a third of the footprint; the highest candidate wins.
    """
    pts = as_array("points_g", points_g, np.float64, (None, 3))
    if not len(pts):
        raise InputError("object_support needs at least one point")
    if tolerance < 0 or footprint_height < 0 or bottom_rank < 1:
        raise InputError(f"need tolerance, footprint_height >= 0 and bottom_rank >= 1, got {tolerance}, "
                         f"{footprint_height}, {bottom_rank}")
    k = min(bottom_rank, len(pts)) - 1
    bottom = float(np.partition(pts[:, 2], k)[k])
    foot = pts[pts[:, 2] <= bottom + footprint_height, :2]
    best = ObjectSupport("none", float("nan"), float("nan"))
    if surfaces.floor is not None:
        z = float(np.median(surfaces.floor.level_at(foot)))
        best = ObjectSupport(surfaces.floor_kind, z, bottom - z)
    for top in surfaces.tops:
        if top.z <= bottom + tolerance and (best.kind == "none" or top.z > best.z) and \
                np.mean(top.covers(foot)) >= 1.0 / 3.0:
            best = ObjectSupport("table", float(top.z), bottom - float(top.z))
    return best


def _box_corners(part_parameters: np.ndarray) -> np.ndarray:
    """(8 P, 3) corners of the axis-aligned part boxes ``(cx, cy, cz, hx, hy, hz)`` (P, 6)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    c, h = part_parameters[:, None, :3], part_parameters[:, None, 3:]
    return (c + signs[None] * h).reshape(-1, 3)


def result_bottom(result: ObjectResult, gravity_from_world: Optional[np.ndarray] = None,
                  points_canonical: Optional[np.ndarray] = None) -> float:
    """The lowest gravity-frame height of a fitted result: of ``points_canonical`` (M, 3) (e.g. the
    exported mesh's vertices) when given, else of the corners of its part boxes."""
    g = np.eye(4) if gravity_from_world is None else as_array("gravity_from_world", gravity_from_world, np.float64, (4, 4))
    pts = _box_corners(result.part_parameters) if points_canonical is None else \
        as_array("points_canonical", points_canonical, np.float64, (None, 3))
    if not len(pts):
        raise InputError("the result has no geometry to measure its bottom")
    m = g @ result.world_from_object
    return float(np.min(pts @ m[2, :3] + m[2, 3]))


def snap_to_support(result: ObjectResult, support_z: float, tolerance: float,
                    gravity_from_world: Optional[np.ndarray] = None,
                    points_canonical: Optional[np.ndarray] = None) -> ObjectResult:
    """``result`` moved along gravity up so that its bottom (:func:`result_bottom`) touches
    ``support_z``, when the gap is at most ``tolerance`` (floating above or sunk below); otherwise
    (the scan shows it elsewhere, or no support: NaN) ``result`` unchanged.

    gravity_from_world : (4, 4) the scan frame -> gravity frame transform the support height is in
        (``frame.json``'s ``gravity_from_input``); identity when the result is already in it.
    Returns a new ObjectResult (the input is not modified); only ``world_from_object`` changes.
    """
    if not isinstance(result, ObjectResult):
        raise InputError(f"snap_to_support expects an ObjectResult, got {type(result).__name__}")
    if not tolerance >= 0:
        raise InputError(f"tolerance must be >= 0, got {tolerance}")
    if support_z is None or not np.isfinite(support_z):
        return result
    g = np.eye(4) if gravity_from_world is None else as_array("gravity_from_world", gravity_from_world, np.float64, (4, 4))
    gap = result_bottom(result, g, points_canonical) - float(support_z)
    if abs(gap) > tolerance or gap == 0.0:
        return result
    lift = np.eye(4)
    lift[2, 3] = -gap
    world_from_object = np.linalg.inv(g) @ lift @ g @ result.world_from_object
    return replace(result, world_from_object=world_from_object, fit=dict(result.fit),
                   runners_up=list(result.runners_up))

