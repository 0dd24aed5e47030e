"""Wall removal that follows the wall's warp and thickness and keeps what stands against it.

A wall plane's removal band used to be measured from every point near the plane, so furniture
standing against the wall (a desk's top edge, a nightstand's side, a cabinet's side panel) widened
the band to its maximum and then lost its back 5-20 cm with it. Two rules tell them apart:

**The wall as a floor** (:func:`wall_surfaces`, :func:`wall_surface_mask`; the default, see
``SupportConfig.wall_columns``). In the wall's own frame (:func:`wall_frame`: two coordinates in
its plane, the distance in front of it as height) a wall is a floor turned sideways and nothing
stands behind it, so the floor's machinery (:mod:`scan2cad_jrd.frontend.floor`) applies as it is:

* **surface**: a level per cell of the wall's plane (its lowest layer), so a reconstructed wall
  warped by several cm (ScanNet scene0000_00: its own points from 6-7 cm behind to 4-7 cm in front
  of one plane) is followed instead of being covered by an 8 cm band; cells raised above their
  neighbours (the back of a cabinet hiding the wall) take the wall's level from around them;
* **band**: the wall's thickness measured *behind* that surface (only wall lies there);
* **columns**: a band point is kept when the space in front of it continues into an object
  (points within ``column_radius`` in the wall's plane, up to ``column_height`` in front of the
  band, none of them another wall, the floor or the ceiling) and its own neighbourhood is not
  parallel to the wall. Bare wall has nothing in front of it and goes whatever its normals, so a
  noisy depth-sensor wall (normals parallel to it for only half its points) is removed as before;
* **fragments** (:func:`wall_fragments`): what is left within ``max_band`` of a wall (what a flat
  band would have taken) and reaches no further into the room, nor lies right beside something
  that does, is wall too: the folds of a curtain, a window frame, a bulge of the warped wall.

**Protrusions** (:func:`wall_bands`, :func:`wall_mask`; ``SupportConfig.wall_keep_protrusions``):
by the local surface orientation alone.

* **thickness**: the band is measured only on the points whose local normal is parallel to the
  wall's (within ``parallel_deg``): the wall's own surface, not the sides and tops of what stands
  against it. The plane is the wall's layer nearest the room and a reconstructed wall is warped by
  several cm (ScanNet: 5-95 % of its points from 5-10 cm behind to 3.5 cm in front of one plane), so
  the band is a high quantile of those residuals, not a spread about the plane;
* **protrusions**: from ``max_band`` behind the plane (the wall is warped: furniture pushed
  against it reaches behind its plane) to the band in front, a point is removed only if its own
  neighbourhood is parallel to the wall too. A shelf top, a desk edge, a cabinet side leave the wall
  plane (their normals turn away from the wall's) and are kept; points within ``core_band`` of the
  plane and every point further behind it go. A noisy wall's normals are not parallel to it
  everywhere, so part of it stays.

Limits (both): an object's face lying flat against the wall inside the band (a poster, a flat
screen mounted on the wall, a desk's back panel, the back panel of a bookcase seen through its
shelves) cannot be told from the wall and goes with it; a curtain hanging in front of the wall
keeps its band points like furniture does.

Planes are ``(nx, ny, nz, d)`` with ``n . x = d`` and the normal pointing into the room; points
are (N, 3) in the planes' frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.floor import FloorConfig, FloorSurface, floor_mask, floor_surface, local_normals


@dataclass(frozen=True)
class WallBandConfig:
    """min_band : the smallest band (m); core_band : points this close to the plane are always
    removed (m); max_band : the largest (m); quantile : the
    band is this quantile of the wall's own residuals (those within ``max_band``); parallel_deg : a local normal
    within this of the wall's is wall surface; normal_radius, normal_neighbours : the PCA
    neighbourhood of the local normal; min_wall_points : with fewer parallel points near a wall
    than this its band is ``min_band`` (too little to measure)."""

    min_band: float = 0.02
    core_band: float = 0.005
    max_band: float = 0.08
    quantile: float = 0.9
    parallel_deg: float = 30.0
    normal_radius: float = 0.06
    normal_neighbours: int = 30
    min_wall_points: int = 30

    def __post_init__(self) -> None:
        if not 0 <= self.core_band <= self.min_band <= self.max_band or self.min_band <= 0:
            raise InputError(f"need 0 <= core_band <= min_band <= max_band, min_band > 0, got {self.core_band}, "
                             f"{self.min_band}, {self.max_band}")
        if not 0 < self.quantile < 1:
            raise InputError(f"quantile must be in (0, 1), got {self.quantile}")
        if not 0 < self.parallel_deg < 90:
            raise InputError(f"parallel_deg must be in (0, 90), got {self.parallel_deg}")
        if not self.normal_radius > 0 or self.normal_neighbours < 3:
            raise InputError("normal_radius must be > 0 and normal_neighbours >= 3")


def _parallel(normals: np.ndarray, plane: np.ndarray, config: WallBandConfig) -> np.ndarray:
    return np.abs(normals @ plane[:3]) >= np.cos(np.radians(config.parallel_deg))


def _near_index(points: np.ndarray, planes: Sequence[np.ndarray], reach: float) -> np.ndarray:
    """Indices of the points within ``reach`` (either side) of any plane."""
    near = np.zeros(len(points), bool)
    for plane in planes:
        near |= np.abs(points @ plane[:3] - plane[3]) <= reach
    return np.flatnonzero(near)


def _normals_near(points: np.ndarray, index: np.ndarray, config: WallBandConfig) -> np.ndarray:
    """(len(index), 3) local normals of ``points[index]`` among all of ``points``."""
    if len(index) == 0:
        return np.zeros((0, 3))
    return local_normals(points, index, config.normal_radius, config.normal_neighbours)


def wall_bands(points: np.ndarray, planes: Sequence[np.ndarray], config: WallBandConfig = WallBandConfig(),
               normals: Optional[np.ndarray] = None) -> np.ndarray:
    """(W,) float64 removal band per wall plane of ``planes`` ((4,) each) from the residuals of the
    points of ``points`` (N, 3) within ``max_band`` of it whose local normal is parallel to it
    (``normals`` (N, 3) when known, else estimated): their ``quantile``, clipped to
    [``min_band``, ``max_band``]."""
    pts = np.asarray(points, np.float64)
    near = _near_index(pts, planes, config.max_band)
    nrm = _normals_near(pts, near, config) if normals is None else np.asarray(normals, np.float64)[near]
    bands = np.full(len(planes), config.min_band)
    for k, plane in enumerate(planes):
        res = pts[near] @ plane[:3] - plane[3]
        own = (np.abs(res) <= config.max_band) & _parallel(nrm, plane, config)
        if np.count_nonzero(own) >= config.min_wall_points:
            bands[k] = np.clip(np.quantile(res[own], config.quantile), config.min_band, config.max_band)
    return bands


def wall_mask(points: np.ndarray, planes: Sequence[np.ndarray], bands: Sequence[float],
              config: WallBandConfig = WallBandConfig(), normals: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: the points of ``points`` (N, 3) that are wall: behind a plane or within
    ``min_band`` in front of it, or within its band with a local normal parallel to it (see the
    module doc). ``normals`` (N, 3): the points' normals when known (else estimated where needed)."""
    pts = np.asarray(points, np.float64)
    if len(planes) != len(bands):
        raise InputError(f"{len(planes)} wall planes but {len(bands)} bands")
    drop = np.zeros(len(pts), bool)
    maybe = np.zeros(len(pts), bool)
    res_all = [pts @ p[:3] - p[3] for p in planes]
    for res, band in zip(res_all, bands):
        drop |= (res < -config.max_band) | (np.abs(res) <= config.core_band)
        maybe |= (res >= -config.max_band) & (res <= band)
    cand = np.flatnonzero(maybe & ~drop)
    if len(cand) == 0:
        return drop
    nrm = _normals_near(pts, cand, config) if normals is None else np.asarray(normals, np.float64)[cand]
    for plane, res, band in zip(planes, res_all, bands):
        inside = (res[cand] >= -config.max_band) & (res[cand] <= band)
        drop[cand[inside & _parallel(nrm, plane, config)]] = True
    return drop



def _in_plane_axes(normal: np.ndarray) -> np.ndarray:
    """(3, 2) an orthonormal basis of the plane perpendicular to the unit ``normal`` (3,)."""
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    a = np.cross(normal, helper)
    a /= np.linalg.norm(a)
    return np.c_[a, np.cross(normal, a)]


def wall_frame(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(N, 3) float64 ``points`` (N, 3) in the frame of the wall ``plane`` (4,): two coordinates in
    the wall's plane (a fixed basis of it) and the signed distance in front of it (Z, into the
    room). In this frame the wall is a floor and what stands against it stands on it."""
    n = np.asarray(plane[:3], np.float64)
    pts = np.asarray(points, np.float64)
    return np.c_[pts @ _in_plane_axes(n), pts @ n - float(plane[3])]


def wall_surfaces(points: np.ndarray, planes: Sequence[np.ndarray], config: FloorConfig) -> List[FloorSurface]:
    """Per wall plane of ``planes`` ((4,) each, normal into the room) the wall's own surface over
    its plane (:func:`wall_frame`): its warp (a level per ``config.cell``, the lowest layer: nothing
    stands behind a wall) and its removal band from its thickness measured behind that level, by
    :func:`~.floor.floor_surface` on ``points`` (N, 3)."""
    return [floor_surface(wall_frame(points, p), config) for p in planes]


def wall_surface_mask(points: np.ndarray, planes: Sequence[np.ndarray], surfaces: Sequence[FloorSurface],
                      config: FloorConfig, not_carrier: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: the points of ``points`` (N, 3) that are wall: at most the band in front of a
    wall's warped surface (``surfaces``, from :func:`wall_surfaces`), or behind it, except band
    points whose column perpendicular to the wall continues into an object in front of it (the
    floor's column rule, :func:`~.floor.floor_mask`, in the wall's frame: ``column_min_points``
    within ``column_radius`` in the wall's plane, up to ``column_height`` in front of the band) and
    whose own neighbourhood is not parallel to the wall. No wall carries another's column (a corner)
    and neither does ``not_carrier`` (N,) bool (the floor band, the ceiling)."""
    if len(planes) != len(surfaces):
        raise InputError(f"{len(planes)} wall planes but {len(surfaces)} wall surfaces")
    frames = [wall_frame(points, p) for p in planes]
    raw = [f[:, 2] - s.level_at(f[:, :2]) <= s.band_at(f[:, :2]) for f, s in zip(frames, surfaces)]
    base = np.zeros(len(frames[0]) if frames else 0, bool) if not_carrier is None else np.asarray(not_carrier, bool)
    drop = np.zeros(len(base), bool)
    for k, (f, s) in enumerate(zip(frames, surfaces)):
        exclude = base.copy()
        for j, r in enumerate(raw):
            if j != k:
                exclude |= r
        drop |= floor_mask(f, s, config, exclude=exclude)
    return drop


def wall_fragments(points: np.ndarray, planes: Sequence[np.ndarray], surfaces: Sequence[FloorSurface],
                   kept: np.ndarray, depth: float, radius: float, attach: float) -> np.ndarray:
    """(N,) bool: the points of ``points`` (N, 3) among ``kept`` (N,) bool that belong to a piece
    lying wholly within ``depth`` in front of a wall's surface (``surfaces``, from
    :func:`wall_surfaces`) and attached to nothing that reaches further: the kept points near the
    walls are joined into pieces where closer than ``radius``; a piece reaching no point further
    than ``depth`` from every wall is a fragment unless one of its points lies within ``attach``
    of a piece that does (one hop: a curtain's far folds do not hold on to its near ones through a
    chain of them). A curtain fold, a window frame, a bulge of a warped wall, a poster: what the
    flat band of ``depth`` took with the wall and no object standing in the room holds on to.
    Furniture against a wall reaches into the room and stays whole."""
    if len(planes) != len(surfaces):
        raise InputError(f"{len(planes)} wall planes but {len(surfaces)} wall surfaces")
    out = np.zeros(len(points), bool)
    if not len(planes):
        return out
    rel = np.full(len(points), np.inf)
    for plane, surface in zip(planes, surfaces):
        f = wall_frame(points, plane)
        rel = np.minimum(rel, f[:, 2] - surface.level_at(f[:, :2]))
    shell = np.flatnonzero(np.asarray(kept, bool) & (rel <= depth + 2.0 * max(radius, attach)))
    if not len(shell):
        return out
    pts = points[shell]
    tree = cKDTree(pts)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(shell), len(shell)))
    _, comp = connected_components(graph, directed=False)
    deep = np.zeros(comp.max() + 1, bool)
    deep[comp[rel[shell] > depth]] = True
    on_deep = deep[comp]
    if on_deep.any() and attach > 0:
        near = np.isfinite(cKDTree(pts[on_deep]).query(pts[~on_deep], k=1, distance_upper_bound=attach)[0])
        held = np.zeros(comp.max() + 1, bool)
        held[comp[~on_deep][near]] = True
        on_deep |= held[comp]
    out[shell[~on_deep & (rel[shell] <= depth)]] = True
    return out
