"""Front-end stages: ``denoise``, ``support``, ``segment``, ``canonicalise`` (:mod:`scan2cad_jrd.frontend`).

Every cloud these stages write stays in the *input* frame and units (a subset of the scan's own
points), so the exported CAD models overlay the user's scan. What the stages learn about the frame
travels in a ``frame`` artifact (``frame.json``, the latest one wins):

* ``metric_from_input`` (4, 4): the unit scale (mm/cm → m) found by ``denoise`` (identity in metres);
* ``gravity_from_input`` (4, 4): input → gravity frame (Z up, metres, floor at Z = 0) found by
  ``support``; absent before it (and in pipelines without it: then the input's Z is taken as up).

Outputs (fixed names in each stage folder):

* denoise: ``cloud.npz`` (kept points), ``frame.json``;
* support: ``cloud.npz`` (floor, walls and ceiling removed), ``frame.json`` (planes too, and the
  support surfaces: the floor's height map and the table tops, gravity frame);
* segment: ``objects/<NN>.npz`` per instance and ``objects.json``;
* canonicalise: ``objects.json`` with each object's ``world_from_object`` (canonical → input frame,
  yaw 0: the pose stage turns it) and the surface it stands on (``support_kind``, ``support_z``,
  ``support_gap``, gravity frame; :mod:`scan2cad_jrd.frontend.object_support`).

Nothing left to work on (all points removed, no instance found, every object too small) is a
StageError ("no object found"), so the item fails alone.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, NamedTuple, Optional

import numpy as np

from scan2cad_jrd.errors import InputError, PathLike, StageError
from scan2cad_jrd.frontend.denoise import DenoiseConfig
from scan2cad_jrd.frontend.object_support import SupportSurfaces, object_support, support_surfaces
from scan2cad_jrd.frontend.segment import SegmentConfig
from scan2cad_jrd.frontend.support import SupportConfig
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.pipeline.artifacts import ObjectEntry, read_cloud, read_objects, write_cloud, write_objects
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.objects import OBJECTS_FILE, write_object_clouds
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.structures._checks import as_array

FRAME_FORMAT = "scan2cad-frame/1"
FRAME_FILE = "frame.json"
SCAN_KINDS = frozenset({"scan", "photos"})


# ------------------------------------------------------------------------------------ frame artifact


class ScanFrame(NamedTuple):
    """metric_from_input : (4, 4) float64 unit scale; gravity_from_input : (4, 4) float64 or None."""

    metric_from_input: np.ndarray
    gravity_from_input: Optional[np.ndarray]

    @property
    def up_frame_from_input(self) -> np.ndarray:
        """(4, 4): the gravity frame when known, else the metric input frame (its Z taken as up)."""
        return self.metric_from_input if self.gravity_from_input is None else self.gravity_from_input


IDENTITY_FRAME = ScanFrame(np.eye(4), None)


def write_frame(path: PathLike, frame: ScanFrame, extra: Optional[Dict[str, Any]] = None) -> Path:
    """Write ``frame.json`` atomically (``extra``: JSON-able details, e.g. the support planes)."""
    doc = {"format": FRAME_FORMAT, "metric_from_input": np.asarray(frame.metric_from_input, np.float64).tolist(),
           "gravity_from_input": None if frame.gravity_from_input is None
           else np.asarray(frame.gravity_from_input, np.float64).tolist(), **(extra or {})}
    return write_json_atomic(path, doc)


def read_frame(path: PathLike) -> ScanFrame:
    """Read a ``frame.json`` (InputError naming the file when it is not one)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("format") != FRAME_FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {FRAME_FORMAT}")
        g = doc.get("gravity_from_input")
        return ScanFrame(as_array("metric_from_input", doc["metric_from_input"], np.float64, (4, 4)),
                         None if g is None else as_array("gravity_from_input", g, np.float64, (4, 4)))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"not a scan frame file ({e})", path) from e


def read_support_surfaces(path: PathLike) -> Optional[SupportSurfaces]:
    """The support surfaces stored in a ``frame.json`` by the support stage, or None when it has
    none (written before the support stage, or by an older version)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8")).get("support", {}).get("surfaces")
        return None if doc is None else SupportSurfaces.from_json(doc)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"malformed support surfaces in a scan frame file ({e})", path) from e


def latest_frame(inputs: StageInputs) -> ScanFrame:
    """The frame of the most recent upstream ``frame`` output, or the identity when none ran."""
    if not any("frame" in r.outputs for r in inputs.upstream.values()):
        return IDENTITY_FRAME
    return read_frame(inputs.latest("frame")[1])


def _apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _metric(cloud: PointCloud, frame: ScanFrame) -> PointCloud:
    if np.allclose(frame.metric_from_input, np.eye(4)):
        return cloud
    out = cloud.transformed(frame.metric_from_input)
    out.units = "m"
    return out


def _too_few(item: StageInputs, n: int, need: int) -> InputError:
    return InputError(f"the scan has {n} points (need at least {need})", item.item.root)


def _latest_cloud(inputs: StageInputs) -> PointCloud:
    return read_cloud(inputs.latest("cloud")[1])


# ------------------------------------------------------------------------------------------- denoise


@dataclass(frozen=True)
class DenoiseStageConfig(DenoiseConfig):
    """:class:`~scan2cad_jrd.frontend.denoise.DenoiseConfig` (metres) plus:

    units : "auto" (detect mm/cm from the extent, see :mod:`scan2cad_jrd.frontend.units`), or force
        "m" | "cm" | "mm"; apply_suggested_units : in "auto" mode use the detected unit (else warn
        only); min_points : fewer input or remaining points is an error.
    """

    units: str = "auto"
    apply_suggested_units: bool = True
    min_points: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")
        from scan2cad_jrd.frontend.units import UnitsConfig

        UnitsConfig(units=self.units)  # validates the unit name


class DenoiseStage(Stage):
    """Units, voxel downsampling and outlier removal (see the module docstring)."""

    name = "denoise"
    version = 1
    Config = DenoiseStageConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: DenoiseStageConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.denoise import denoise
        from scan2cad_jrd.frontend.units import UnitsConfig, resolve_units

        cloud = _latest_cloud(inputs)
        if len(cloud) < config.min_points:
            raise _too_few(inputs, len(cloud), config.min_points)
        units = resolve_units(cloud, UnitsConfig(units=config.units, apply_suggested=config.apply_suggested_units))
        frame = ScanFrame(units.metric_from_input, None)
        res = denoise(_metric(cloud, frame), config)
        if len(res.kept_index) < config.min_points:
            raise StageError(self.name, f"denoising left {len(res.kept_index)} of {len(cloud)} points "
                             f"(need at least {config.min_points}); counts {res.counts}", item=inputs.item.name)
        out = write_cloud(workspace.dir / "cloud.npz", cloud.select(res.kept_index))
        fr = write_frame(workspace.dir / FRAME_FILE, frame,
                         {"units": {"scale": units.scale, "detected": units.detected_unit,
                                    "suggested_scale": units.suggested_scale, "input_diagonal": units.diagonal}})
        warnings = [*units.warnings, *res.warnings]
        summary = {"counts": dict(res.counts), "voxel_size": res.voxel_size, "units_scale": units.scale,
                   "detected_unit": units.detected_unit, "warnings": warnings}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- support


@dataclass(frozen=True)
class SupportStageConfig(SupportConfig):
    """:class:`~scan2cad_jrd.frontend.support.SupportConfig` (metres, degrees) plus:

    margin : removal band around floor, walls and ceiling; 0 uses the noise-adaptive bands of the
        detection (or its threshold); min_points : fewer points left after the removal is "no object".
    """

    margin: float = 0.0
    min_points: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.margin < 0 or self.min_points < 1:
            raise ValueError(f"margin must be >= 0 and min_points >= 1, got {self.margin}, {self.min_points}")


def _plane_list(planes) -> List[List[float]]:
    return [np.asarray(p, np.float64).round(9).tolist() for p in planes]


class SupportStage(Stage):
    """Gravity frame from the floor (or table top), floor/wall/ceiling points removed."""

    name = "support"
    version = 2
    Config = SupportStageConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: SupportStageConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.support import find_support, remove_support

        cloud = _latest_cloud(inputs)
        frame = latest_frame(inputs)
        metric = _metric(cloud, frame)
        sup = find_support(metric, config)
        off = remove_support(metric, sup, config.margin or None)
        gravity = sup.gravity_from_input @ frame.metric_from_input
        n_left = len(off.kept_index)
        if n_left < config.min_points:
            raise StageError(self.name, f"no object found: {len(cloud) - n_left} of {len(cloud)} points lie on the "
                             f"{sup.support_kind if sup.support_kind != 'none' else 'support'}, walls or ceiling",
                             item=inputs.item.name)
        out = write_cloud(workspace.dir / "cloud.npz", cloud.select(off.kept_index))
        planes = {"support_kind": sup.support_kind, "method": sup.method, "up_metric": sup.up.round(9).tolist(),
                  "floor_plane_metric": None if sup.floor_plane is None else _plane_list([sup.floor_plane])[0],
                  "wall_planes_metric": _plane_list(sup.wall_planes), "table_planes_metric": _plane_list(sup.table_planes),
                  "ceiling_plane_metric": None if sup.ceiling_plane is None else _plane_list([sup.ceiling_plane])[0],
                  "surfaces": support_surfaces(sup, metric.points).to_json()}
        fr = write_frame(workspace.dir / FRAME_FILE, ScanFrame(frame.metric_from_input, gravity), {"support": planes})
        summary = {"support_kind": sup.support_kind, "method": sup.method, "n_walls": len(sup.wall_planes),
                   "n_tables": len(sup.table_planes), "ceiling": sup.ceiling_plane is not None,
                   "n_points_in": len(cloud), "n_points_kept": n_left, "warnings": list(sup.warnings)}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- segment


@dataclass(frozen=True)
class SegmentStageConfig(SegmentConfig):
    """:class:`~scan2cad_jrd.frontend.segment.SegmentConfig` (metres, gravity frame) plus:

    instance_attribute : when the cloud carries this per-point attribute, its labels (>= 0) are the
        instances (those with at least ``min_cluster_points`` points) and clustering is skipped;
        "" (default) always clusters.
    """

    instance_attribute: str = ""


class SegmentStage(Stage):
    """Object instances of the support-free cloud (DBSCAN + split of merged clusters)."""

    name = "segment"
    version = 1
    Config = SegmentStageConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: SegmentStageConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.segment import instances_from_attribute, segment_instances

        cloud = _latest_cloud(inputs)
        frame = latest_frame(inputs)
        up = frame.up_frame_from_input
        seg_cloud = PointCloud(_apply(up, cloud.points), attributes=dict(cloud.attributes), units="m")
        attr = config.instance_attribute
        if attr and attr in cloud.attributes:
            seg = instances_from_attribute(seg_cloud, attr)
            keep = [i for i, idx in enumerate(seg.instances) if len(idx) >= config.min_cluster_points]
            instances, ids = [seg.instances[i] for i in keep], [seg.ids[i] for i in keep]
            if len(keep) < len(seg.instances):
                seg.warnings.append(f"{len(seg.instances) - len(keep)} labelled instance(s) with fewer than "
                                    f"min_cluster_points={config.min_cluster_points} points dropped")
            method = f"attribute:{attr}"
        else:
            seg = segment_instances(seg_cloud, config)
            instances, ids = list(seg.instances), list(seg.ids)
            method = "dbscan"
        warnings = list(seg.warnings)
        if frame.gravity_from_input is None:
            warnings.append("no support stage ran: the input's Z axis is taken as up")
        if not instances:
            raise StageError(self.name, f"no object found among {len(cloud)} points"
                             + (f" ({'; '.join(warnings[:2])})" if warnings else ""), item=inputs.item.name)
        out = write_object_clouds(workspace, cloud, instances, ids)
        sizes = [np.ptp(seg_cloud.points[i], axis=0).round(4).tolist() for i in instances]
        summary = {"n_objects": len(instances), "method": method, "n_points": [int(len(i)) for i in instances],
                   "extents_m": sizes, "n_split": seg.n_split, "n_merged": seg.n_merged, "warnings": warnings}
        return StageResult(outputs={"objects": out}, summary=summary)


# -------------------------------------------------------------------------------------- canonicalise


@dataclass(frozen=True)
class CanonicaliseConfig:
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


class CanonicaliseStage(Stage):
    """Each object's canonical frame: gravity up, bbox centre at 0, unit diagonal, yaw 0."""

    name = "canonicalise"
    version = 2
    Config = CanonicaliseConfig

    def run(self, inputs: StageInputs, config: CanonicaliseConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.objects import canonicalize

        _, objects_path = inputs.latest("objects")
        entries = read_objects(objects_path)
        frame = latest_frame(inputs)
        up = frame.up_frame_from_input
        surfaces = None
        if frame.gravity_from_input is not None:
            surfaces = read_support_surfaces(inputs.latest("frame")[1])
        out: List[ObjectEntry] = []
        warnings: List[str] = []
        diagonals: Dict[str, float] = {}
        supports: Dict[str, Optional[Dict[str, Any]]] = {}
        for e in entries:
            pts = e.read_points(inputs.item_dir).points
            if len(pts) < config.min_points:
                warnings.append(f"object {e.instance} has {len(pts)} points (< min_points {config.min_points}): dropped")
                continue
            try:
                obj = canonicalize(pts, up, 0.0)
            except ValueError as err:  # all points coincide
                warnings.append(f"object {e.instance}: {err}: dropped")
                continue
            kind = z = gap = None
            if surfaces is not None:
                sup = object_support(_apply(up, pts), surfaces, config.support_tolerance)
                if sup.kind != "none":
                    kind, z, gap = sup.kind, sup.z, sup.gap
            out.append(ObjectEntry(e.instance, e.points, obj.world_from_canonical, e.category, kind, z, gap))
            diagonals[str(e.instance)] = round(float(obj.normalization.scale), 6)
            supports[str(e.instance)] = None if kind is None else {"kind": kind, "z": round(z, 4), "gap": round(gap, 4)}
        if not out:
            raise StageError(self.name, "no object found" + (f" ({'; '.join(warnings[:3])})" if warnings else ""),
                             item=inputs.item.name)
        path = write_objects(workspace.dir / OBJECTS_FILE, out)
        summary = {"n_objects": len(out), "n_dropped": len(entries) - len(out), "diagonal": diagonals,
                   "support": supports, "warnings": warnings}
        return StageResult(outputs={"objects": path}, summary=summary)


def register_stages(registry) -> None:
    for cls in (DenoiseStage, SupportStage, SegmentStage, CanonicaliseStage):
        registry.register(cls)
