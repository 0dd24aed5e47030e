"""Support planes: gravity direction, floor (or table top) at Z = 0, walls and ceiling.

Planes are found by seeded RANSAC applied repeatedly to the points not yet explained
(:mod:`scan2cad_jrd.geometry.planes`), then once more on the points with horizontal normals (Open3D
normal estimation) to catch walls. The up direction comes from the plane normals, not the file axes:
among the planes near an up *hint* ("+z" for world-frame files, "-y" with the sensor above the
support for camera frames, chosen automatically) the most supported family of near-parallel planes
gives the direction and its lowest member is the floor. A scan with no floor (a table top seen from
above) gets the dominant horizontal plane as its support. The RANSAC floor is then refined into a
robust plane through per-cell floor levels with a warped height map and a removal band measured
from the floor's thickness (:mod:`scan2cad_jrd.frontend.floor`), so a thick, slightly warped
reconstructed floor neither tilts the gravity frame nor cuts the feet of what stands on it; walls
are removed with a band that follows their measured noise (depth noise grows with range).

Planes are stored as ``(nx, ny, nz, d)`` with ``n . x = d`` in the *input* frame (the convention of
``CADSource.symmetry_plane``); the floor normal points up, wall normals point into the room.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.floor import FloorConfig, FloorSurface, fit_floor_plane, floor_mask, floor_surface
from scan2cad_jrd.frontend.margins import MarginConfig, band_from_residuals, floor_margin_grid
from scan2cad_jrd.frontend.walls import WallBandConfig, wall_bands, wall_fragments, wall_mask, wall_surface_mask, \
    wall_surfaces
from scan2cad_jrd.geometry.planes import PlaneSearchConfig, Surface, angle_deg, extract_planes, fit_plane, \
    merge_layers, with_min_fraction
from scan2cad_jrd.structures import PointCloud

logger = logging.getLogger(__name__)

_AXES = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}


@dataclass(frozen=True)
class SupportConfig:
    """Support-plane detection (lengths in metres, angles in degrees).

    distance_threshold : RANSAC inlier distance; also the band removed around floor and walls.
    ransac_iterations : hypotheses per plane (see :mod:`scan2cad_jrd.geometry.planes`).
    max_rejections : stop searching after this many rejected planes in a row (noise, curved parts).
    max_planes : planar surfaces extracted at most.
    layer_merge_distance : parallel planes closer than this are layers of one surface.
    min_inlier_fraction : a plane needs at least this fraction of the (RANSAC-subsampled) points.
    max_shoulder_ratio : planarity test: the points at distance (t, 2t] from a plane (t the
        threshold) over those within t must stay below this. A uniform profile (a slab cut through a
        volume, a curved cap) gives 1.0; Gaussian noise with sigma = t gives 0.40, sigma = 1.5 t 0.64,
        so noisy far-range planes still pass. Computed on all points, not only those still unexplained.
    max_tilt_deg : a plane is horizontal (vertical) when its normal is within this of up (of the
        horizontal plane); also the tolerance for "near-parallel".
    up_hint : "auto", "camera", or an axis "+z", "-y", ... used to pick which planes can be
        horizontal. "camera": a depth camera's frame (x right, y down, z forward, sensor at the
        origin): up is near -y and the sensor is above the support. "auto": "camera" when every point
        is in front of the sensor (z > 0), else "+z" and then "-y".
    max_hint_angle_deg : a plane can be horizontal only if its normal is within this of the hint.
    max_camera_pitch_deg : in camera frames, how far the camera may look down (or up): the
        support's up normal must lie within this of -y.
    trust_file_up_axis : use the hint axis itself as up (no estimate from the planes).
    detect_walls : look for walls and a ceiling.
    wall_min_height : vertical extent a wall's inliers must span.
    wall_min_width : horizontal extent a wall's inliers must span.
    wall_min_fill : fraction of the 10 cm cells of a wall's bounding rectangle its inliers must fill.
    max_behind_fraction : a wall or ceiling has at most this fraction of all points behind it.
    max_behind_ratio : ... and at most this many points per wall inlier right behind it (within its
        width and height).
    wall_depth_tolerance : points less than this behind a wall do not count as behind it (a far wall
        seen at a grazing angle spreads over parallel depth layers tens of cm apart).
    table_min_height : a horizontal plane this far above the floor is a table top.
    ceiling_min_height : a horizontal plane this far above the floor with the scene below it is a ceiling.
    scene : "auto", "room" or "tabletop"; "auto" calls the support a table when its inliers span less
        than ``table_max_extent`` and no wall was found.
    table_max_extent : see ``scene``.
    align_walls : turn about Z so the largest wall is axis-aligned.
    adaptive_margin : remove floor and walls with a band that follows their measured noise (depth
        noise grows with range). Walls: ``margin_sigmas`` robust standard deviations of the
        residuals, clipped to [1, ``max_margin_factor``] x the threshold. Floor: its measured
        thickness per cell of ``floor_cell`` (see ``robust_floor``), clipped the same way. Off: the
        band is the threshold everywhere.
    robust_floor : refine the RANSAC floor into a robust plane through per-cell floor levels, with a
        warped height map and a thickness-adaptive band (:mod:`scan2cad_jrd.frontend.floor`). Off:
        the RANSAC plane, flat, with ``margin_sigmas`` robust sigmas of the heights per cell of
        ``margin_cell`` as band.
    floor_cell : XY cell of the floor height map and band (m).
    floor_tilt_prior_deg : a world-frame up hint ("+z", ...) within ``floor_prior_max_deg`` of the
        plane-based up is a tilt prior of this standard deviation (camera frames have none).
    floor_max_warp : how far the floor may depart from its plane (m).
    keep_columns : never remove floor-band points whose column continues upward into an object
        within ``column_radius`` (m) (legs, casters, pedestals); see :func:`~.floor.floor_mask`.
        On by default. Measured (2026-12-17, with the segment stage's enclosed-piece and fragment
        merges and wall-strip drop): ScanNet scene0000_00 floor loss 1.9 % -> 0.8 % mean of the 22
        furniture objects, 9 -> 3 of them above 2 % (benchmarks/results/real_rooms.md), recall the
        same (1/22), one more exported object (a 161-point raised-floor piece where floor meets wall:
        precision 1/4 -> 1/5); generated rooms (test_synth_rooms.py) 18/20 either way, the e2e scans
        (the single chair that once came out as two objects included) pass, and on the 20 + 20
        generated rooms of bench_reconstructed.py found / spurious go 58/59 / 16 of 75 -> 58/59 /
        17 of 76 (reconstructed) and 45/51 / 20 of 65 -> 45/51 / 22 of 68 (depth views), mesh better
        than Poisson 31 -> 34 of 59 and 21/45 -> 20/46. It was off because
        on the generated single-chair scan (tests/e2e) the band points it kept made a small
        disconnected fragment beside the chair a second object; the segment stage's merges now
        absorb it.
    wall_keep_protrusions : measure a wall's band on its own surface (points whose local normal is
        parallel to the wall's within ``wall_parallel_deg``) and, beyond the threshold, remove only
        such points, so what stands against a wall or protrudes from it keeps its back
        (:mod:`scan2cad_jrd.frontend.walls`); with ``adaptive_margin``. Off (the default): the band
        from all residuals near the wall, every point in it removed. Off by default because,
        re-measured on 2026-12-17 (after the segment stage's wall-strip drop and enclosed-piece
        merge): on ScanNet scene0000_00 it cuts the wall loss from 5.1 % to 0.8 % mean of the 22
        furniture objects (11 -> 2 above 2 %) but finds no more furniture (1/22) and exports curtain
        and wall pieces (precision 1/4 -> 1/7, with ``keep_columns`` 1/5 -> 1/8); on generated depth
        rooms it fails: a noisy depth wall is a layer ~8 cm thick whose PCA normals
        (``normal_radius`` 6 cm) are parallel to the wall for only 50-65 % of its points, so the band
        measured on those collapses to the 2 cm minimum and the rest of the wall stays (room 2002 of
        tests/frontend/test_synth_rooms.py: 12k wall points left, two > 3.5 m clusters dropped with
        a table inside one; recall 18/20 -> 17/20, below the test's 90 %); with both rules the 20
        depth-view rooms of bench_reconstructed.py export 35 spurious objects of 84 (found 48/51)
        against 22 of 68 (found 45/51) with the column rule alone, the reconstructed ones 19 of 78
        against 17 of 76.
    wall_parallel_deg : see ``wall_keep_protrusions``.
    wall_columns : remove each wall as the floor is removed (:func:`~.walls.wall_surface_mask`): in
        the wall's frame, about its warped surface (a level per ``floor_cell`` cell of its plane, up
        to ``floor_max_warp`` from it) with the band measured from its thickness behind that surface,
        keeping band points whose column perpendicular to the wall continues into an object within
        ``wall_column_radius`` (m) (not into another wall, the floor or the ceiling) unless their
        own neighbourhood is parallel to the wall; with ``adaptive_margin``; ignored with
        ``wall_keep_protrusions``. Bare wall has nothing in front of it and goes whatever its
        normals, which is where ``wall_keep_protrusions`` fails on noisy depth walls.
        On by default since 2026-12-17: with the segment stage's remnant rules
        (:mod:`~scan2cad_jrd.frontend.remnants`, floor pieces dropped in rooms) ScanNet
        scene0000_00 exports 41 objects with it and 40 without (precision 4/41 against 4/40, recall
        4/22 either way, secondary recall 11/22 against 10/22) for a wall loss of 0.5 % mean, 1 of
        22 above 2 %, against 5.1 %, 11 of 22 — the issue's 2 % goal — and the SUN RGB-D view 9
        objects against 6. Before those remnant rules (measured the same day, rule off then on) it
        was off because it adds small exported pieces: on ScanNet scene0000_00 (bench_real_rooms.py) the wall loss of the 22
        furniture objects falls from 5.1 % to 0.5 % mean and from 11 to 1 object above 2 % (desk #7
        4.3 %: its back panel lies flat in the wall), recall stays 4/22 (secondary 10/22 -> 11/22),
        floor loss 0.8 % / 3 either way, but 43 objects are exported instead of 42 (precision 4/42
        -> 4/43) and the SUN RGB-D view 10 instead of 7 (three of 52-185 points; its bed's wall loss
        12.4 % -> 10.1 %). Without :func:`~.walls.wall_fragments` ScanNet exported 53 (curtain and
        window pieces of 50-120 points), with its pieces joined at 10 cm 49; the 4 cm join radius
        is what keeps it at 43, tuned on this one room (segment-stage instances on the support
        stage's cloud: 43 at 4 cm, 47 at 5 cm, 44 at 3 cm with 3 objects above 2 % wall loss). Generated rooms: the
        furniture's wall loss 1.38 % -> 0.07 % on the 6 rooms of test_synth_rooms.py (recall 18/20
        either way); bench_reconstructed.py --scans 10: reconstructed found 30/30, spurious 5/35
        either way; depth views found 21/27 either way, spurious 10/31 -> 11/32, the one more from
        room_001, whose run failed with the rule off (the support stage left 171 points, the segment
        stage found no object in them) and now exports one unmatched object; the other nine rooms
        export as many objects either way. The rule also leaves more of the wall-labelled ScanNet
        points (54 % removed against 64 %).
    wall_column_radius : see ``wall_columns``; 5 cm, not the floor's 3 cm, because the ScanNet mesh
        (vh_clean_2) has vertices 2-4 cm apart on flat parts: on the support stage alone (before the
        fragment rule) its wall loss is 0.84 % mean (4 objects above 2 %) with 3 cm, 0.38 % (1) with 5 cm.
    wall_min_fraction : a wall needs at least this fraction of the scan's points.
    max_ransac_points : RANSAC runs on a random subset of at most this many points.
    seed : seed of the subsampling and of the RANSAC hypotheses.
    """

    distance_threshold: float = 0.02
    ransac_iterations: int = 600
    max_rejections: int = 3
    max_planes: int = 8
    layer_merge_distance: float = 0.08
    min_inlier_fraction: float = 0.02
    max_shoulder_ratio: float = 0.7
    max_tilt_deg: float = 10.0
    up_hint: str = "auto"
    max_hint_angle_deg: float = 50.0
    max_camera_pitch_deg: float = 75.0
    trust_file_up_axis: bool = False
    detect_walls: bool = True
    wall_min_height: float = 0.5
    wall_min_width: float = 0.8
    wall_min_fill: float = 0.3
    max_behind_fraction: float = 0.03
    wall_depth_tolerance: float = 0.3
    max_behind_ratio: float = 0.1
    table_min_height: float = 0.2
    ceiling_min_height: float = 1.8
    scene: str = "auto"
    table_max_extent: float = 2.0
    align_walls: bool = True
    adaptive_margin: bool = True
    margin_sigmas: float = 2.5
    max_margin_factor: float = 4.0
    margin_cell: float = 0.5
    robust_floor: bool = True
    floor_cell: float = 0.25
    floor_tilt_prior_deg: float = 2.0
    floor_prior_max_deg: float = 5.0
    floor_max_warp: float = 0.06
    keep_columns: bool = True
    column_radius: float = 0.03
    wall_keep_protrusions: bool = False
    wall_parallel_deg: float = 30.0
    wall_columns: bool = True
    wall_column_radius: float = 0.05
    wall_min_fraction: float = 0.005
    max_ransac_points: int = 30_000
    seed: int = 0

    def plane_search(self) -> PlaneSearchConfig:
        """The RANSAC settings of this config."""
        return PlaneSearchConfig(
            distance_threshold=self.distance_threshold, iterations=self.ransac_iterations, max_planes=self.max_planes,
            min_inlier_fraction=self.min_inlier_fraction, max_shoulder_ratio=self.max_shoulder_ratio,
            max_rejections=self.max_rejections, layer_merge_distance=self.layer_merge_distance,
            merge_tilt_deg=self.max_tilt_deg / 2, max_points=self.max_ransac_points, seed=self.seed)

    def floor(self) -> FloorConfig:
        """The floor settings of this config (bands in [threshold, ``max_margin_factor`` x threshold])."""
        thr = self.distance_threshold
        return FloorConfig(cell=self.floor_cell, tilt_prior_deg=self.floor_tilt_prior_deg,
                           fit_tilt=not self.trust_file_up_axis, max_warp=self.floor_max_warp, min_band=thr,
                           max_band=max(thr, self.max_margin_factor * thr), columns=self.keep_columns,
                           column_radius=self.column_radius)

    def walls(self) -> WallBandConfig:
        """The wall-band settings of this config (bands in [threshold, ``max_margin_factor`` x threshold])."""
        thr = self.distance_threshold
        return WallBandConfig(min_band=thr, max_band=max(thr, self.max_margin_factor * thr),
                              parallel_deg=self.wall_parallel_deg)

    def wall_surface(self) -> FloorConfig:
        """The wall-as-a-floor settings of this config (see ``wall_columns``): the floor's, with
        bands in [threshold, ``max_margin_factor`` x threshold], ``wall_column_radius``, and a band
        of ``margin_sigmas`` standard deviations of a Gaussian wall (its 97.5 % depth x
        ``margin_sigmas`` / 1.96), as the flat wall band has: a noisy depth wall is a thick
        Gaussian layer, and the floor's 1.1 x leaves 1.4 % of it in front of the band."""
        return replace(self.floor(), columns=True, column_radius=self.wall_column_radius,
                       band_factor=self.margin_sigmas / 1.96)

    def __post_init__(self) -> None:
        if not self.distance_threshold > 0:
            raise InputError(f"distance_threshold must be > 0, got {self.distance_threshold}")
        if self.ransac_iterations < 1 or self.max_planes < 1:
            raise InputError("ransac_iterations and max_planes must be >= 1")
        if not 0 < self.min_inlier_fraction < 1:
            raise InputError(f"min_inlier_fraction must be in (0, 1), got {self.min_inlier_fraction}")
        if not 0 < self.max_tilt_deg < 45:
            raise InputError(f"max_tilt_deg must be in (0, 45), got {self.max_tilt_deg}")
        if self.up_hint not in ("auto", "camera") and self.up_hint not in _AXES:
            raise InputError(f"up_hint must be 'auto', 'camera' or one of {sorted(_AXES)}, got {self.up_hint!r}")
        if self.scene not in ("auto", "room", "tabletop"):
            raise InputError(f"scene must be 'auto', 'room' or 'tabletop', got {self.scene!r}")
        if self.max_ransac_points < 100:
            raise InputError(f"max_ransac_points must be >= 100, got {self.max_ransac_points}")
        if not 0 < self.floor_prior_max_deg < 45:
            raise InputError(f"floor_prior_max_deg must be in (0, 45), got {self.floor_prior_max_deg}")
        self.floor()  # validates the floor settings
        self.walls()
        self.wall_surface()


@dataclass
class SupportResult:
    """Gravity frame and structural planes of a scan.

    gravity_from_input : (4, 4) float64 rigid transform; Z up, the support plane at Z = 0.
    up : (3,) float64 unit up direction in the input frame.
    support_kind : "floor", "table" (table-top scan: the table top is the support) or "none".
    floor_plane : (4,) float64 ``(n, d)``, n up, of the support plane, or None.
    floor_index : (K,) int64 input indices within ``distance_threshold`` of it.
    wall_planes, wall_indices : per wall, (4,) plane (normal into the room) and (K,) int64 indices.
    table_planes, table_indices : horizontal planes above the support (table tops in a room).
    ceiling_plane, ceiling_index : the ceiling (normal pointing down into the room) or None.
    planes : (P, 4) float64 every accepted planar surface (its best-supported layer).
    floor_band : thickness above ``floor_plane`` that is still floor (quantised depth layers of the
        RANSAC plane; 0 with the robust floor, whose band is in ``floor_surface``).
    floor_surface : the floor's height map and removal band over the gravity-frame XY plane, or
        None (then the band is ``floor_band`` + the threshold above the flat plane).
    floor_removal : the settings :func:`support_mask` removes the floor with (columns).
    wall_margins : per wall, its removal band (with ``wall_surfaces``: the median of its cells' bands).
    wall_removal : the settings :func:`support_mask` removes the walls with (protrusions kept), or
        None: every point within the band goes.
    wall_surfaces : per wall, its warped surface and band over its plane, in the frame of
        :func:`~.walls.wall_frame` (``SupportConfig.wall_columns``), or empty.
    wall_surface_removal : the settings :func:`support_mask` removes the walls about those surfaces
        with (columns), or None.
    distance_threshold : the inlier band used.
    method : how up was found: "planes", "file_axis" or "hint" (no usable plane).
    warnings : human-readable notes.
    """

    gravity_from_input: np.ndarray
    up: np.ndarray
    support_kind: str
    floor_plane: Optional[np.ndarray]
    floor_index: np.ndarray
    wall_planes: List[np.ndarray]
    wall_indices: List[np.ndarray]
    table_planes: List[np.ndarray]
    table_indices: List[np.ndarray]
    ceiling_plane: Optional[np.ndarray]
    ceiling_index: np.ndarray
    planes: np.ndarray
    distance_threshold: float
    method: str
    warnings: List[str] = field(default_factory=list)
    floor_band: float = 0.0
    floor_surface: Optional[FloorSurface] = None
    floor_removal: FloorConfig = field(default_factory=FloorConfig)
    wall_margins: List[float] = field(default_factory=list)
    wall_removal: Optional[WallBandConfig] = None
    wall_surfaces: List[FloorSurface] = field(default_factory=list)
    wall_surface_removal: Optional[FloorConfig] = None


class SupportRemoval(NamedTuple):
    """cloud : the points left; kept_index : (M,) int64 ascending indices into the input cloud."""

    cloud: PointCloud
    kept_index: np.ndarray


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) float64 smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: turn half a circle about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``angle`` radians about +Z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def looks_like_camera_frame(points: np.ndarray) -> bool:
    """True when every point is in front of a sensor at the origin looking along +Z (z > 0)."""
    return bool(len(points) and points[:, 2].min() > 0.0)


def _vertical_planes(points: np.ndarray, up: np.ndarray, heights: np.ndarray, config: SupportConfig) -> List[Surface]:
    """Vertical planar surfaces (wall candidates) of ``points`` (N, 3) above the floor.

    RANSAC over the whole scan rarely samples a small wall once floor and furniture dominate, so it
    is run again on the points whose estimated normal (Open3D, on a seeded subsample) is horizontal.
    """
    o3d = open3d()

    rng = np.random.default_rng([config.seed, 7])
    sel = np.flatnonzero(heights > 3 * config.distance_threshold)
    sampling = 1.0 if len(sel) <= config.max_ransac_points else config.max_ransac_points / len(sel)
    if len(sel) > config.max_ransac_points:
        sel = np.sort(rng.choice(sel, config.max_ransac_points, replace=False))
    if len(sel) < 10:
        return []
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points[sel])
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=5 * config.distance_threshold, max_nn=30))
    normals = np.asarray(pcd.normals)
    horizontal = np.abs(normals @ up) < np.sin(np.radians(config.max_tilt_deg))
    cand = points[sel[horizontal]]
    if len(cand) < 10:
        return []
    # The wall threshold is a fraction of the whole scan: rescale it to this sampled candidate subset.
    frac = min(0.5, config.wall_min_fraction * len(points) * sampling / len(cand))
    planes = extract_planes(cand, with_min_fraction(config.plane_search(), frac, 1))
    return [p for p in planes if abs(angle_deg(p.normal, up) - 90.0) <= config.max_tilt_deg]


def _hint_order(points: np.ndarray, config: SupportConfig) -> Tuple[List[np.ndarray], bool]:
    """The up hints to try, in order, and whether the sensor sits at the origin (camera frame)."""
    if config.up_hint == "camera":
        return [np.array(_AXES["-y"])], True
    if config.up_hint != "auto":
        return [np.array(_AXES[config.up_hint])], False
    if looks_like_camera_frame(points):
        return [np.array(_AXES["-y"])], True
    return [np.array(_AXES["+z"]), np.array(_AXES["-y"])], False


def _inliers(points: np.ndarray, normal: np.ndarray, d: float, thr: float) -> np.ndarray:
    return np.flatnonzero(np.abs(points @ normal - d) <= thr)


def _extent(points: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Extents of ``points`` (K, 3) along each row of ``axes`` (A, 3)."""
    proj = points @ axes.T
    return proj.max(0) - proj.min(0) if len(points) else np.zeros(len(axes))


def _empty_result(up: np.ndarray, points: np.ndarray, thr: float, warnings: List[str], method: str,
                  surfaces: Sequence[Surface] = ()) -> SupportResult:
    """No support plane: rotate the hint axis to +Z and put the lowest point (1st percentile) at 0."""
    m = np.eye(4)
    m[:3, :3] = rotation_between(up, [0.0, 0.0, 1.0])
    if len(points):
        m[2, 3] = -float(np.percentile(points @ up, 1.0))
    return SupportResult(m, up, "none", None, np.zeros(0, np.int64), [], [], [], [], None, np.zeros(0, np.int64),
                         _planes_array(surfaces), thr, method, warnings)


def _planes_array(surfaces: Sequence[Surface]) -> np.ndarray:
    if not surfaces:
        return np.zeros((0, 4))
    return np.array([s.as_plane() for s in surfaces], np.float64)


def _horizontal_family(surfaces: List[Surface], members: List[np.ndarray], hints: List[np.ndarray],
                       config: SupportConfig, sensor_at_origin: bool = False):
    """The surfaces that can be horizontal: for the first hint with candidates, the near-parallel
    family holding the most points (or, with a trusted axis, those within tilt of it). Normals are
    signed towards the hint; in a camera frame (``sensor_at_origin``) they are signed so that the
    sensor is above the plane and must then lie within ``max_camera_pitch_deg`` of the hint, which
    rules out walls facing the camera and ceilings. Returns ``(hint, [(surface, indices), ...])``."""
    for hint in hints:
        cands = []
        for srf, idx in zip(surfaces, members):
            if sensor_at_origin:
                up_srf = srf if srf.d < 0 else srf.flipped()  # the origin on the positive side
                ang = float(np.degrees(np.arccos(np.clip(up_srf.normal @ hint, -1.0, 1.0))))
                if ang <= config.max_camera_pitch_deg:
                    cands.append((up_srf, idx))
            elif angle_deg(srf.normal, hint) <= config.max_hint_angle_deg:
                cands.append((srf if srf.normal @ hint > 0 else srf.flipped(), idx))
        if not cands:
            continue
        if config.trust_file_up_axis:
            group = [(s, i) for s, i in cands if angle_deg(s.normal, hint) <= config.max_tilt_deg]
        else:
            group, best_total = [], -1
            for s0, _ in cands:
                g = [(s, i) for s, i in cands if angle_deg(s.normal, s0.normal) <= config.max_tilt_deg]
                total = sum(len(i) for _, i in g)
                if total > best_total:
                    group, best_total = g, total
        if group:
            return hint, group
    return hints[0], []


def _robust_floor(pts: np.ndarray, up: np.ndarray, floor_d: float, hint: np.ndarray, sensor_at_origin: bool,
                  config: SupportConfig, name: str) -> Tuple[np.ndarray, float]:
    """The RANSAC floor ``up . x = floor_d`` refined by :func:`~.floor.fit_floor_plane` (see
    ``SupportConfig.robust_floor``); the initial plane when the refinement fails or turns too far."""
    rot0 = rotation_between(up, [0.0, 0.0, 1.0])
    g = pts @ rot0.T
    g[:, 2] -= floor_d
    prior = None
    if not sensor_at_origin and (config.trust_file_up_axis or angle_deg(up, hint) <= config.floor_prior_max_deg):
        p = rot0 @ (hint / np.linalg.norm(hint))
        if p[2] > 0.5:
            prior = (-float(p[0] / p[2]), -float(p[1] / p[2]))
    plane = fit_floor_plane(g, config.floor(), prior)
    if plane is None:
        return up, floor_d
    n_g = np.array([-plane.slope_x, -plane.slope_y, 1.0])
    norm = float(np.linalg.norm(n_g))
    new_up = rot0.T @ (n_g / norm)
    if angle_deg(new_up, up) > config.max_tilt_deg:
        logger.debug("%s: robust floor turned %.1f deg from the RANSAC plane: kept the plane", name,
                     angle_deg(new_up, up))
        return up, floor_d
    return new_up, float((plane.offset + floor_d) / norm)


def find_support(cloud: PointCloud, config: SupportConfig = SupportConfig()) -> SupportResult:
    """Find gravity, the support plane, walls, table tops and ceiling of ``cloud`` (see module doc).

    Never raises on scene content: a scan without a usable plane gets a gravity frame from the up hint
    and a warning; an empty cloud gets the identity frame and a warning.
    """
    if not isinstance(cloud, PointCloud):
        raise InputError(f"find_support expects a PointCloud, got {type(cloud).__name__}")
    pts = cloud.points
    thr = config.distance_threshold
    warnings: List[str] = []
    name = cloud.source_file or "scan"
    hints, sensor_at_origin = _hint_order(pts, config)
    if config.trust_file_up_axis and config.up_hint == "auto":
        hints, sensor_at_origin = [np.array(_AXES["+z"])], False
    if len(pts) < 3:
        warnings.append(f"only {len(pts)} points: no support plane can be found")
        logger.warning("%s: %s", name, warnings[-1])
        return _empty_result(hints[0], pts, thr, warnings, "hint")
    surfaces = extract_planes(pts, config.plane_search())
    members = [s.inliers(pts, thr) for s in surfaces]
    hint, group = _horizontal_family(surfaces, members, hints, config, sensor_at_origin)
    if not group:
        warnings.append(
            f"no support plane found ({len(surfaces)} planes, none near-horizontal for up hint "
            f"{np.round(hints[0], 3).tolist()}): gravity taken from the hint axis"
        )
        logger.warning("%s: %s", name, warnings[-1])
        return _empty_result(hints[0].astype(np.float64), pts, thr, warnings,
                             "file_axis" if config.trust_file_up_axis else "hint", surfaces)
    if hint is not hints[0]:
        warnings.append(f"no horizontal plane near the first up hint {np.round(hints[0], 3).tolist()}; "
                        f"used {np.round(hint, 3).tolist()}")
        logger.warning("%s: %s", name, warnings[-1])
    if config.trust_file_up_axis:
        up_guess = hint.astype(np.float64)
    else:
        w = np.array([len(i) for _, i in group], np.float64)
        up_guess = (np.array([s.normal for s, _ in group]) * w[:, None]).sum(0)
        up_guess /= np.linalg.norm(up_guess)
    heights = np.array([float(np.mean(pts[i] @ up_guess)) for _, i in group])
    order = np.argsort(heights)
    # Surfaces within a few thresholds of the lowest are one surface seen with thickness or noise (a
    # slab's side band, a second RANSAC pass over a noisy floor): take the best supported of them.
    close = order[heights[order] <= heights[order[0]] + 3 * thr]
    first = int(close[np.argmax([len(group[i][1]) for i in close])])
    rest = [int(i) for i in order if i not in close]
    floor_srf, floor_members = group[first]
    if config.trust_file_up_axis:
        up = up_guess
        floor_d = float(np.median(pts[_inliers(pts, floor_srf.normal, floor_srf.d, thr)] @ up))
        method = "file_axis"
    else:
        up, floor_d = fit_plane(pts[_inliers(pts, floor_srf.normal, floor_srf.d, thr)])
        if up @ up_guess < 0:
            up, floor_d = -up, -floor_d
        method = "planes"
    floor_band = max(0.0, floor_srf.d_hi - floor_srf.d)
    if config.robust_floor:
        up, floor_d = _robust_floor(pts, up, floor_d, hint, sensor_at_origin, config, name)
        floor_band = 0.0
    heights_g = pts @ up - floor_d
    floor_idx = np.flatnonzero((heights_g >= -thr) & (heights_g <= floor_band + thr))
    rot = rotation_between(up, [0.0, 0.0, 1.0])
    walls: List[Tuple[np.ndarray, np.ndarray]] = []
    ceiling: Optional[Tuple[np.ndarray, np.ndarray]] = None
    tables: List[Tuple[np.ndarray, np.ndarray]] = []
    if config.detect_walls:
        wall_candidates = merge_layers(list(surfaces) + _vertical_planes(pts, up, heights_g, config),
                                       config.plane_search())
        for srf in wall_candidates:
            idx = srf.inliers(pts, thr)
            if abs(angle_deg(srf.normal, up) - 90.0) > config.max_tilt_deg:
                continue
            side = pts @ srf.normal
            reach = max(3 * thr, config.wall_depth_tolerance)
            if np.mean(side < srf.d_lo - reach) > np.mean(side > srf.d_hi + reach):
                srf, side = srf.flipped(), -side
            if np.mean(side < srf.d_lo - reach) > config.max_behind_fraction:
                continue
            # A wall's own points lie above the floor band: every vertical plane meets the floor in a
            # strip of floor points, which would lend a 38 cm stool front the floor's width.
            idx = idx[heights_g[idx] > floor_band + thr]
            if len(idx) < 10:
                continue
            hz = heights_g[idx]
            u = pts[idx] @ np.cross(up, srf.normal)
            height, width = float(np.ptp(hz)), float(np.ptp(u))
            if height < config.wall_min_height or width < config.wall_min_width:
                continue
            # A wall is a filled rectangle, not a few posts (table legs, chair backs) that share a plane.
            cells = np.unique(np.floor(np.c_[u - u.min(), hz - hz.min()] / 0.1).astype(np.int64), axis=0)
            fill = len(cells) / (np.floor(width / 0.1 + 1) * np.floor(height / 0.1 + 1))
            if fill < config.wall_min_fill:
                continue
            # Nothing stands right behind a wall: a cabinet front at the edge of a wall-less room has
            # its own sides (or the real wall) behind it.
            behind = np.flatnonzero(side < srf.d_lo - reach)
            ub = pts[behind] @ np.cross(up, srf.normal)
            local = np.count_nonzero((ub >= u.min()) & (ub <= u.max()) & (heights_g[behind] >= hz.min())
                                     & (heights_g[behind] <= hz.max()))
            if local <= config.max_behind_ratio * len(idx):
                walls.append((srf.as_plane(srf.d_hi), idx))  # the layer nearest the room
    for srf, idx in (group[i] for i in rest):
        h = float(np.mean(heights_g[idx]))
        if h < config.table_min_height:
            continue
        above = np.mean(heights_g > h + (srf.d_hi - srf.d) + 3 * thr)
        if config.detect_walls and h >= config.ceiling_min_height and above <= config.max_behind_fraction:
            if ceiling is None or len(idx) > len(ceiling[1]):
                down = srf.flipped()
                ceiling = (down.as_plane(down.d_hi), idx)  # the lowest layer
            continue
        tables.append((srf.as_plane(), idx))
    if config.scene == "room":
        kind = "floor"
    elif config.scene == "tabletop":
        kind = "table"
    else:
        ext = _extent(pts[floor_idx], rot[:2]).max() if len(floor_idx) else 0.0
        kind = "table" if (ext < config.table_max_extent and not walls) else "floor"
    below = float(np.mean(heights_g < -3 * thr))
    if kind == "floor" and below > 0.2:
        warnings.append(f"{below:.0%} of the points lie below the floor plane: up may be wrong")
        logger.warning("%s: %s", name, warnings[-1])
    # Align the largest wall with a gravity-frame axis (objects in rooms usually follow the walls).
    if config.align_walls and walls:
        n_w = rot @ max(walls, key=lambda w: len(w[1]))[0][:3]
        ang = float(np.arctan2(n_w[1], n_w[0]))
        turn = -(ang - np.round(ang / (np.pi / 2)) * (np.pi / 2))
        rot = rotation_z(turn) @ rot
    m = np.eye(4)
    m[:3, :3] = rot
    m[2, 3] = -floor_d
    wall_margins = [thr] * len(walls)
    mcfg = MarginConfig(thr, config.margin_sigmas, config.max_margin_factor, config.margin_cell)
    fcfg = config.floor()
    pts_g = pts @ rot.T + m[:3, 3]
    surface: Optional[FloorSurface] = None
    if config.robust_floor:
        surface = floor_surface(pts_g, fcfg, fixed_band=None if config.adaptive_margin else thr)
    elif config.adaptive_margin:
        # Noise about the best layer; quantised layers above it widen the measured spread themselves.
        surface = floor_margin_grid(pts_g, mcfg)
    wall_removal = config.walls() if (config.adaptive_margin and config.wall_keep_protrusions) else None
    wall_surf: List[FloorSurface] = []
    if wall_removal is not None:
        wall_margins = [float(b) for b in wall_bands(pts, [plane for plane, _ in walls], wall_removal)]
    elif config.adaptive_margin and config.wall_columns and walls:
        wall_surf = wall_surfaces(pts, [plane for plane, _ in walls], config.wall_surface())
        wall_margins = [float(np.median(s.band)) for s in wall_surf]
    elif config.adaptive_margin:
        wall_margins = [band_from_residuals(pts @ plane[:3] - plane[3], mcfg) for plane, _ in walls]
    if surface is not None:
        rel = pts_g[:, 2] - surface.level_at(pts_g[:, :2])
        band = surface.band_at(pts_g[:, :2])
        floor_idx = np.flatnonzero((rel >= -band) & (rel <= band))
    logger.debug("%s: up %s, %s at d=%.3f, %d walls, %d tables", name, np.round(up, 3), kind, floor_d,
                 len(walls), len(tables))
    return SupportResult(
        gravity_from_input=m,
        up=np.asarray(up, np.float64),
        support_kind=kind,
        floor_plane=np.r_[up, floor_d],
        floor_index=floor_idx,
        wall_planes=[p for p, _ in walls],
        wall_indices=[i for _, i in walls],
        table_planes=[p for p, _ in tables],
        table_indices=[i for _, i in tables],
        ceiling_plane=None if ceiling is None else ceiling[0],
        ceiling_index=np.zeros(0, np.int64) if ceiling is None else ceiling[1],
        planes=_planes_array(surfaces),
        distance_threshold=thr,
        method=method,
        warnings=warnings,
        floor_band=floor_band,
        floor_surface=surface,
        floor_removal=fcfg,
        wall_margins=wall_margins,
        wall_removal=wall_removal,
        wall_surfaces=wall_surf,
        wall_surface_removal=config.wall_surface() if wall_surf else None,
    )


def support_mask(points: np.ndarray, result: SupportResult, margin: Optional[float] = None) -> np.ndarray:
    """(N,) bool: True for points of ``points`` (N, 3, input frame) on or behind the support plane,
    walls or ceiling: signed distance at most the removal band (``margin`` when given, else the
    noise-adaptive bands of ``result``, else its detection threshold). Floor-band points whose column
    continues upward into an object are kept (``result.floor_removal.columns``); with
    ``result.wall_surfaces`` (and no ``margin``) the walls are removed about their warped surfaces
    and wall-band points whose column continues into the room into an object are kept
    (:func:`~.walls.wall_surface_mask`)."""
    thr = result.distance_threshold
    drop = np.zeros(len(points), bool)
    wall_bands = result.wall_margins if (margin is None and len(result.wall_margins) == len(result.wall_planes)) \
        else [thr if margin is None else margin] * len(result.wall_planes)
    if result.ceiling_plane is not None:
        plane = result.ceiling_plane
        drop |= points @ plane[:3] - plane[3] <= (thr if margin is None else margin)
    pts_g = surface = None
    if result.floor_plane is not None:
        g = result.gravity_from_input
        pts_g = points @ g[:3, :3].T + g[:3, 3]
        surface = result.floor_surface
        if surface is None:
            surface = FloorSurface.flat(result.floor_band + (thr if margin is None else margin))
        elif margin is not None:
            surface = replace(surface, band=np.full(surface.band.shape, float(margin)), default_band=float(margin))
    if margin is None and result.wall_removal is not None and len(wall_bands):
        drop |= wall_mask(points, result.wall_planes, wall_bands, result.wall_removal)
    elif margin is None and result.wall_surface_removal is not None \
            and len(result.wall_surfaces) == len(result.wall_planes) and len(wall_bands):
        not_carrier = drop.copy()  # the ceiling and the floor band carry no column
        if pts_g is not None:
            not_carrier |= pts_g[:, 2] - surface.level_at(pts_g[:, :2]) <= surface.band_at(pts_g[:, :2])
        wcfg = result.wall_surface_removal
        drop |= wall_surface_mask(points, result.wall_planes, result.wall_surfaces, wcfg, not_carrier)
        # what the flat band of max_band would have taken and no object in the room holds on to
        drop |= wall_fragments(points, result.wall_planes, result.wall_surfaces, ~drop & ~not_carrier,
                               wcfg.max_band, 2.0 * thr, 2.0 * wcfg.column_radius)
    else:
        for plane, band in zip(result.wall_planes, wall_bands):
            drop |= points @ plane[:3] - plane[3] <= band
    if pts_g is not None:
        drop |= floor_mask(pts_g, surface, result.floor_removal, exclude=drop)
    return drop


def remove_support(cloud: PointCloud, result: SupportResult, margin: Optional[float] = None) -> SupportRemoval:
    """Drop the points on or behind the support plane (floor, or table top in table-top scans), the
    walls and the ceiling of ``result``; ``cloud`` is in the same (input) frame ``result`` was found in.
    """
    keep = np.flatnonzero(~support_mask(cloud.points, result, margin))
    return SupportRemoval(cloud.select(keep), keep)
