"""The scan front-end as one chain: units + denoise → support → segment → canonicalise (→ yaw).

:data:`STEPS` is the order; each step is one function with one config, used the same way by
:func:`process_scan` (the whole chain in memory), the pipeline's front-end stages (one stage per
step, each rerunnable alone: :mod:`scan2cad_jrd.pipeline.stages.frontend`) and
``benchmarks/bench_frontend.py``:

* :func:`denoise_step` — the length unit (``metric_from_input``), voxel downsampling and outliers;
* :func:`support_step` — the gravity frame from the floor or table top (``gravity_from_input``),
  floor / wall / ceiling points removed;
* :func:`segment_step` — object instances (DBSCAN + split of merged clusters, a per-point
  instance attribute, or, for a mesh scan, the mesh's over-segmentation merged into objects:
  :mod:`scan2cad_jrd.frontend.mesh_segments`, :mod:`scan2cad_jrd.frontend.mesh_objects`; by
  default only for the clusters DBSCAN finds too large for one object, ``oversize_mesh_fallback``;
  for all of it with ``mesh_segmentation`` on);
* :func:`canonicalise_step` — each object's canonical frame (gravity up, bounding-box centre at 0,
  unit diagonal; yaw 0 unless a yaw scorer is given), too small objects dropped.

Every step takes the cloud in the *input* frame and units (a subset of the scan's own points) plus
the :class:`ScanFrame` learned so far, so what the stages write overlays the user's scan.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import List, NamedTuple, Optional, Sequence

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.denoise import DenoiseConfig, DenoiseResult, denoise
from scan2cad_jrd.frontend.mesh_objects import MeshObjectConfig, segment_objects
from scan2cad_jrd.frontend.mesh_segments import MeshSegmentConfig, over_segment
from scan2cad_jrd.frontend.objects import CanonicalObject, apply_transform, canonicalize
from scan2cad_jrd.frontend.segment import (SegmentConfig, SegmentResult, instances_from_attribute, keep_instance,
                                           segment_instances)
from scan2cad_jrd.frontend.support import SupportConfig, SupportRemoval, SupportResult, find_support, remove_support
from scan2cad_jrd.frontend.units import UnitsConfig, UnitsResult, resolve_units
from scan2cad_jrd.frontend.yaw import YawConfig, YawResult, YawScorer, estimate_yaw
from scan2cad_jrd.structures import PointCloud

logger = logging.getLogger(__name__)

STEPS = ("denoise", "support", "segment", "canonicalise")


# ---------------------------------------------------------------------------------------------- frame


class ScanFrame(NamedTuple):
    """What the chain knows about the input frame.

    metric_from_input : (4, 4) float64 the unit scale (mm/cm → m; identity in metres);
    gravity_from_input : (4, 4) float64 input → gravity frame (Z up, metres, floor at Z = 0), or
        None before the support step (then the input's Z is taken as up).
    """

    metric_from_input: np.ndarray
    gravity_from_input: Optional[np.ndarray]

    @property
    def up_frame_from_input(self) -> np.ndarray:
        """(4, 4): the gravity frame when known, else the metric input frame (its Z taken as up)."""
        return self.metric_from_input if self.gravity_from_input is None else self.gravity_from_input


IDENTITY_FRAME = ScanFrame(np.eye(4), None)


def in_metres(cloud: PointCloud, frame: ScanFrame) -> PointCloud:
    """``cloud`` (input frame) scaled to metres by ``frame`` (the same object in metres)."""
    if np.allclose(frame.metric_from_input, np.eye(4)):
        return cloud
    out = cloud.transformed(frame.metric_from_input)
    out.units = "m"
    return out


# -------------------------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class DenoiseStepConfig:
    """units : how the scan's length unit is found (``[stages.denoise.units]``, a
    :class:`~scan2cad_jrd.frontend.units.UnitsConfig`: ``units = "auto"`` detects mm/cm from the
    extent, or force "m" | "cm" | "mm"); filter : voxel downsampling and outlier removal in metres
    (``[stages.denoise.filter]``, a :class:`~scan2cad_jrd.frontend.denoise.DenoiseConfig`);
    min_points : fewer input or remaining points is an error.
    """

    units: UnitsConfig = UnitsConfig()
    filter: DenoiseConfig = DenoiseConfig()
    min_points: int = 10

    def __post_init__(self) -> None:
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")


@dataclass(frozen=True)
class SupportStepConfig:
    """detect : floor, wall and ceiling detection (``[stages.support.detect]``, a
    :class:`~scan2cad_jrd.frontend.support.SupportConfig`, metres and degrees);
    margin : removal band around floor, walls and ceiling; 0 uses the noise-adaptive bands of the
        detection (or its threshold); min_points : fewer points left after the removal is "no object".
    min_kept_share : when the walls leave less than this share of the points the floor
        removal alone leaves, they took the room's furniture with them: they are the faces of the
        objects (a cabinet's front or side seen from one side in a scan whose real walls are hardly
        seen), so they are not removed and a warning says so (0: off). On generated depth-view room
        seed 1 two cabinet faces were taken as walls and left 171 of ~21k points (0.8 %), no object;
        on ScanNet scene0000_00 and the other generated rooms the walls leave far more.
    """

    detect: SupportConfig = SupportConfig()
    margin: float = 0.0
    min_points: int = 10
    min_kept_share: float = 0.02

    def __post_init__(self) -> None:
        if self.margin < 0 or self.min_points < 1 or not 0 <= self.min_kept_share < 1:
            raise ValueError(f"margin must be >= 0, min_points >= 1 and min_kept_share in [0, 1), got "
                             f"{self.margin}, {self.min_points}, {self.min_kept_share}")


@dataclass(frozen=True)
class SegmentStepConfig:
    """cluster : instance clustering (``[stages.segment.cluster]``, a
    :class:`~scan2cad_jrd.frontend.segment.SegmentConfig`, metres, gravity frame);
    instance_attribute : when the cloud carries this per-point attribute, its labels (>= 0) are the
        instances (those with at least ``cluster.min_cluster_points`` points) and clustering is
        skipped; "" (default) always clusters.
    mesh_segmentation : when the scan is a mesh whose triangles are given (:class:`ScanMesh`),
        segment its over-segmentation (``mesh_segments``, ``mesh_objects``; the object filters of
        ``cluster``) instead of DBSCAN. Off by default: on ScanNet scene0000_00 it finds 5/22
        furniture objects at IoU 0.5 in 43 pieces against DBSCAN's 1/22 in the segmentation alone
        (benchmarks/results/real_rooms.md), but on generated reconstructed room meshes fewer than
        DBSCAN (47/59 against 52/59).
    oversize_mesh_fallback : when the scan is a mesh whose triangles are given and DBSCAN makes a
        cluster larger than ``cluster.max_size`` (objects joined through their contacts into a
        room-sized cluster, which DBSCAN alone drops), the vertices of those clusters only are
        segmented with the mesh segmentation (the whole mesh over-segmented once, the merges
        restricted to those vertices; same object filters); DBSCAN's other instances stay as they
        are. Point clouds without triangles, and meshes without an oversized cluster, are
        segmented exactly as without it. Ignored when ``mesh_segmentation`` is on. On by default:
        on ScanNet scene0000_00 (4 room-sized clusters) 5/22 furniture objects at IoU 0.5 in 43
        instances against DBSCAN's 1/22 in 4 (segmentation alone; benchmarks/results/real_rooms.md);
        on 20 generated reconstructed room meshes 18 rooms are unchanged (no oversized cluster)
        and the other two gain an object (55/59 against DBSCAN's 54/59).
    floor_min_top : when the support is a floor, an instance's top must be at least this high (m):
        what stays lower is floor the floor removal left (raised floor where it meets a wall, a
        rug's edge, a skirting board: 7-15 cm), lower than any piece of furniture (seats, beds, low
        tables and bins rise 25 cm and more). A table-top scan (support "table") keeps
        ``cluster.min_top_height`` (a phone on a desk). On ScanNet scene0000_00 two such floor
        pieces (83 and 161 points, tops 10 and 19 cm) were exported as "chairs"; on generated rooms
        floor pieces 4-11 cm high.
    """

    cluster: SegmentConfig = SegmentConfig()
    instance_attribute: str = ""
    mesh_segmentation: bool = False
    oversize_mesh_fallback: bool = True
    mesh_segments: MeshSegmentConfig = MeshSegmentConfig()
    mesh_objects: MeshObjectConfig = MeshObjectConfig()
    floor_min_top: float = 0.2

    def __post_init__(self) -> None:
        if self.floor_min_top < 0:
            raise ValueError(f"floor_min_top must be >= 0, got {self.floor_min_top}")

    def for_support(self, support_kind: Optional[str]) -> "SegmentStepConfig":
        """This config for a scan whose support is ``support_kind``: on a floor, ``cluster.min_top_height``
        raised to ``floor_min_top``."""
        if support_kind != "floor" or self.floor_min_top <= self.cluster.min_top_height:
            return self
        return replace(self, cluster=replace(self.cluster, min_top_height=self.floor_min_top))


@dataclass(frozen=True)
class CanonicaliseStepConfig:
    """min_points : objects with fewer points are dropped with a warning (the model needs a shape).
    support_tolerance : an object stands on a table top at most this far above its bottom (m).
    """

    min_points: int = 30
    support_tolerance: float = 0.02

    def __post_init__(self) -> None:
        if self.min_points < 3:
            raise ValueError(f"min_points must be >= 3, got {self.min_points}")
        if self.support_tolerance < 0:
            raise ValueError(f"support_tolerance must be >= 0, got {self.support_tolerance}")


@dataclass(frozen=True)
class FrontendConfig:
    """Every step of the chain (see :data:`STEPS`), plus ``yaw``: the yaw search of
    :func:`process_scan` when a scorer is given."""

    denoise: DenoiseStepConfig = field(default_factory=DenoiseStepConfig)
    support: SupportStepConfig = field(default_factory=SupportStepConfig)
    segment: SegmentStepConfig = field(default_factory=SegmentStepConfig)
    canonicalise: CanonicaliseStepConfig = field(default_factory=CanonicaliseStepConfig)
    yaw: YawConfig = field(default_factory=YawConfig)


# ---------------------------------------------------------------------------------------------- steps


class DenoiseStep(NamedTuple):
    """frame : the unit scale found (no gravity yet); units : the unit decision; result : the
    denoising (``result.kept_index`` indexes the input cloud, ``result.cloud`` is in metres)."""

    frame: ScanFrame
    units: UnitsResult
    result: DenoiseResult

    @property
    def warnings(self) -> List[str]:
        return [*self.units.warnings, *self.result.warnings]


def denoise_step(cloud: PointCloud, config: DenoiseStepConfig = DenoiseStepConfig()) -> DenoiseStep:
    """Units, voxel downsampling and outlier removal of ``cloud`` (input frame)."""
    units = resolve_units(cloud, config.units)
    frame = ScanFrame(units.metric_from_input, None)
    return DenoiseStep(frame, units, denoise(in_metres(cloud, frame), config.filter))


class SupportStep(NamedTuple):
    """frame : ``frame`` with ``gravity_from_input`` set; support : the planes found (metric frame);
    removal : what is left (``removal.kept_index`` indexes the given cloud)."""

    frame: ScanFrame
    support: SupportResult
    removal: SupportRemoval


def support_step(cloud: PointCloud, frame: ScanFrame, config: SupportStepConfig = SupportStepConfig()) -> SupportStep:
    """Gravity frame from the floor (or table top) of ``cloud`` (input frame, units by ``frame``);
    floor, wall and ceiling points removed."""
    metric = in_metres(cloud, frame)
    sup = find_support(metric, config.detect)
    off = remove_support(metric, sup, config.margin or None)
    if config.min_kept_share > 0 and sup.wall_planes:
        bare = without_walls(sup)
        floor_only = remove_support(metric, bare, config.margin or None)
        if len(off.kept_index) < config.min_kept_share * len(floor_only.kept_index):
            note = (f"the {len(sup.wall_planes)} wall(s) left {len(off.kept_index)} of the "
                    f"{len(floor_only.kept_index)} points the floor removal leaves (< {config.min_kept_share:.0%}): "
                    "taken as object faces, not removed")
            logger.warning("%s: %s", cloud.source_file or "scan", note)
            sup, off = replace(bare, warnings=[*sup.warnings, note]), floor_only
    return SupportStep(ScanFrame(frame.metric_from_input, sup.gravity_from_input @ frame.metric_from_input), sup, off)


def without_walls(support: SupportResult) -> SupportResult:
    """``support`` without its walls (floor, table tops, ceiling and gravity frame kept)."""
    return replace(support, wall_planes=[], wall_indices=[], wall_margins=[])


class SegmentStep(NamedTuple):
    """cloud : the segmented cloud (up frame of ``frame``, metres); result : the segmentation;
    instances, ids : the instances kept (indices into the given cloud) and their ids; method :
    "dbscan", "mesh", "dbscan+mesh" (the oversize fallback ran) or "attribute:<name>"; warnings : the step's notes."""

    cloud: PointCloud
    result: SegmentResult
    instances: List[np.ndarray]
    ids: List[int]
    method: str
    warnings: List[str]


class ScanMesh(NamedTuple):
    """The triangles of a mesh scan, for :func:`segment_step`: vertices (V, 3) float64 (input
    frame: the points the scan was read as), faces (F, 3) int64 into them, colours (V, 3) in
    [0, 1] or None; index (K,) int64: per point of the cloud being segmented, its vertex."""

    vertices: np.ndarray
    faces: np.ndarray
    colours: Optional[np.ndarray]
    index: np.ndarray


def mesh_segment(cloud: PointCloud, frame: ScanFrame, mesh: ScanMesh, config: SegmentStepConfig,
                 only: Optional[np.ndarray] = None) -> SegmentResult:
    """Instances of ``cloud`` (input frame, support removed; its points are ``mesh.vertices[mesh.index]``)
    from the over-segmentation of the whole mesh: every vertex not in the cloud counts as removed.
    only : (M,) int64 indices into ``cloud``: segment those points only (every other vertex counts
    as removed, so no object holds it)."""
    if len(mesh.index) != len(cloud):
        raise InputError(f"mesh index has {len(mesh.index)} entries for {len(cloud)} points")
    up = apply_transform(frame.up_frame_from_input, mesh.vertices)
    removed = np.ones(len(up), bool)
    removed[mesh.index if only is None else mesh.index[only]] = False
    segs = over_segment(up, mesh.faces, mesh.colours, config.mesh_segments)
    objs = segment_objects(up, segs, removed, config.mesh_objects, config.cluster)
    position = np.full(len(up), -1, np.int64)
    position[mesh.index] = np.arange(len(mesh.index))
    instances = [np.sort(position[i]) for i in objs.instances]
    labels = np.full(len(cloud), -1, np.int64)
    for k, idx in enumerate(instances):
        labels[idx] = k
    warnings = [] if instances else [f"mesh segmentation: no object among {segs.n_segments} segments"]
    return SegmentResult(instances, labels, warnings, 0, list(range(len(instances))), objs.n_merged)


def segment_step(cloud: PointCloud, frame: ScanFrame, config: SegmentStepConfig = SegmentStepConfig(),
                 mesh: Optional[ScanMesh] = None, support_kind: Optional[str] = None) -> SegmentStep:
    """Object instances of ``cloud`` (input frame, support removed), in the up frame of ``frame``.
    mesh : the scan's triangles (used when ``config.mesh_segmentation`` or
    ``config.oversize_mesh_fallback`` is on); support_kind : what the support step found ("floor":
    ``config.floor_min_top`` applies; None: not known, it does not)."""
    config = config.for_support(support_kind)
    seg_cloud = PointCloud(apply_transform(frame.up_frame_from_input, cloud.points), attributes=dict(cloud.attributes),
                           units="m")
    attr = config.instance_attribute
    if attr and attr in cloud.attributes:
        seg = instances_from_attribute(seg_cloud, attr)
        min_points = config.cluster.min_cluster_points
        keep = [i for i, idx in enumerate(seg.instances) if len(idx) >= min_points]
        instances, ids = [seg.instances[i] for i in keep], [seg.ids[i] for i in keep]
        warnings = list(seg.warnings)
        if len(keep) < len(seg.instances):
            warnings.append(f"{len(seg.instances) - len(keep)} labelled instance(s) with fewer than "
                            f"min_cluster_points={min_points} points dropped")
        return SegmentStep(seg_cloud, seg, instances, ids, f"attribute:{attr}", warnings)
    if config.mesh_segmentation and mesh is not None:
        seg = mesh_segment(cloud, frame, mesh, config)
        return SegmentStep(seg_cloud, seg, list(seg.instances), list(seg.ids), "mesh", list(seg.warnings))
    seg = segment_instances(seg_cloud, config.cluster)
    if config.oversize_mesh_fallback and mesh is not None and seg.oversized:
        seg = _oversize_fallback(cloud, seg_cloud.points, frame, mesh, config, seg)
        return SegmentStep(seg_cloud, seg, list(seg.instances), list(seg.ids), "dbscan+mesh", list(seg.warnings))
    return SegmentStep(seg_cloud, seg, list(seg.instances), list(seg.ids), "dbscan", list(seg.warnings))


def _oversize_fallback(cloud: PointCloud, up: np.ndarray, frame: ScanFrame, mesh: ScanMesh, config: SegmentStepConfig,
                       seg: SegmentResult) -> SegmentResult:
    """DBSCAN's instances ``seg`` of ``cloud`` (``up``: (N, 3) its points in the up frame) plus the
    mesh segmentation of its oversized clusters' points (``config.oversize_mesh_fallback``), those
    objects through DBSCAN's object filters (:func:`keep_instance`: wall strips out too);
    instances ordered by first point, ids their positions."""
    only = np.unique(np.concatenate(seg.oversized))
    extra = mesh_segment(cloud, frame, mesh, config, only)
    found = [i for i in extra.instances if keep_instance(up[i], config.cluster, [])]
    instances = sorted([*seg.instances, *found], key=lambda a: int(a[0]))
    labels = np.full(len(cloud), -1, np.int64)
    for k, idx in enumerate(instances):
        labels[idx] = k
    note = (f"{len(seg.oversized)} cluster(s) too large for one object ({len(only)} points) segmented on the "
            f"mesh instead: {len(found)} object(s)")
    logger.info(note)
    return SegmentResult(instances, labels, [*seg.warnings, note], seg.n_split, list(range(len(instances))),
                         seg.n_merged + extra.n_merged, seg.oversized)


class CanonicaliseStep(NamedTuple):
    """objects : the canonical objects kept; kept : their positions in the input list; yaws : per
    kept object, its yaw result (empty without a scorer); warnings : why objects were dropped."""

    objects: List[CanonicalObject]
    kept: List[int]
    yaws: List[YawResult]
    warnings: List[str]


def canonicalise_step(points: Sequence[np.ndarray], frame: ScanFrame,
                      config: CanonicaliseStepConfig = CanonicaliseStepConfig(),
                      names: Optional[Sequence[int]] = None, indices: Optional[Sequence[np.ndarray]] = None,
                      yaw_scorer: Optional[YawScorer] = None, yaw_config: YawConfig = YawConfig()) -> CanonicaliseStep:
    """The canonical frame of each object (``points[i]``: (K_i, 3) in the input frame).

    names : the objects' ids in warnings (default their positions); indices : per object, its
    indices into the scan (kept in :class:`CanonicalObject`); yaw_scorer : when given, each object's
    yaw is estimated (in the gravity frame) and applied, else yaw 0.
    """
    up = frame.up_frame_from_input
    names = list(range(len(points))) if names is None else list(names)
    objects, kept, yaws, warnings = [], [], [], []
    for i, pts in enumerate(points):
        if len(pts) < config.min_points:
            warnings.append(f"object {names[i]} has {len(pts)} points (< min_points {config.min_points}): dropped")
            continue
        yaw, res = 0.0, None
        if yaw_scorer is not None:
            res = estimate_yaw(apply_transform(up, pts), yaw_scorer, yaw_config)
            yaw = res.yaw
        try:
            obj = canonicalize(pts, up, yaw, None if indices is None else indices[i])
        except ValueError as err:  # all points coincide
            warnings.append(f"object {names[i]}: {err}: dropped")
            continue
        objects.append(obj)
        kept.append(i)
        if res is not None:
            yaws.append(res)
    return CanonicaliseStep(objects, kept, yaws, warnings)


# ---------------------------------------------------------------------------------------------- chain


@dataclass
class FrontendResult:
    """What the front-end found in one scan.

    objects : per instance, the canonicalised object (``instance_index`` into the input cloud).
    units, denoise, support, segment : the step results (support on the metric denoised cloud,
        segment on the support-free up-frame cloud).
    segment_index : (K,) int64 input indices of the cloud that was segmented.
    yaws : per object, the yaw result (empty without a scorer).
    warnings : every step's warnings, in order.
    frame : the unit scale and gravity frame found.
    """

    objects: List[CanonicalObject]
    units: UnitsResult
    denoise: DenoiseResult
    support: SupportResult
    segment: SegmentResult
    segment_index: np.ndarray
    yaws: List[YawResult] = field(default_factory=list)
    warnings: List[str] = field(default_factory=list)
    frame: ScanFrame = IDENTITY_FRAME


def process_scan(cloud: PointCloud, config: FrontendConfig = FrontendConfig(),
                 yaw_scorer: Optional[YawScorer] = None, faces: Optional[np.ndarray] = None) -> FrontendResult:
    """Turn one scan into canonical objects: the steps of :data:`STEPS` in order.

    faces : (F, 3) int64 triangles over ``cloud``'s points when the scan is a mesh's vertices (for
    the mesh segmentation: ``config.segment.oversize_mesh_fallback``, ``mesh_segmentation``).

    Raises InputError for a scan with fewer than ``config.denoise.min_points`` points; scans without
    a plane, without objects, in the wrong units or of one huge object give a result with warnings.
    """
    if not isinstance(cloud, PointCloud):
        raise InputError(f"process_scan expects a PointCloud, got {type(cloud).__name__}")
    if len(cloud) < config.denoise.min_points:
        raise InputError(f"scan has {len(cloud)} points (need at least {config.denoise.min_points})",
                         cloud.source_file)
    den = denoise_step(cloud, config.denoise)
    den_cloud = cloud.select(den.result.kept_index)
    sup = support_step(den_cloud, den.frame, config.support)
    segment_index = den.result.kept_index[sup.removal.kept_index]
    mesh = None if faces is None else ScanMesh(cloud.points, np.asarray(faces, np.int64), cloud.colors, segment_index)
    seg = segment_step(den_cloud.select(sup.removal.kept_index), sup.frame, config.segment, mesh,
                       sup.support.support_kind)
    idx = [segment_index[i] for i in seg.instances]
    can = canonicalise_step([cloud.points[i] for i in idx], sup.frame, config.canonicalise, seg.ids, idx,
                            yaw_scorer, config.yaw)
    warnings = [*den.warnings, *sup.support.warnings, *seg.warnings, *can.warnings]
    if not can.objects and len(den_cloud):
        msg = "no objects found"
        if sup.support.support_kind != "none" and len(sup.removal.kept_index) < 0.02 * len(den_cloud):
            msg += f": {1 - len(sup.removal.kept_index) / len(den_cloud):.0%} of the points are floor/walls"
        warnings.append(msg)
        logger.warning("%s: %s", cloud.source_file or "scan", msg)
    return FrontendResult(can.objects, den.units, den.result, sup.support, seg.result, segment_index, can.yaws,
                          warnings, sup.frame)


__all__ = ["STEPS", "ScanFrame", "IDENTITY_FRAME", "in_metres", "DenoiseStepConfig", "SupportStepConfig",
           "SegmentStepConfig", "CanonicaliseStepConfig", "ScanMesh", "mesh_segment", "FrontendConfig", "DenoiseStep", "denoise_step",
           "SupportStep", "support_step", "without_walls", "SegmentStep", "segment_step", "CanonicaliseStep", "canonicalise_step",
           "FrontendResult", "process_scan"]
