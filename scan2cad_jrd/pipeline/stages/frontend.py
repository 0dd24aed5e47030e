"""Front-end stages: ``denoise``, ``support``, ``segment``, ``canonicalise`` (:mod:`scan2cad_jrd.frontend`).

Every cloud these stages write stays in the *input* frame and units (a subset of the scan's own
points), so the exported CAD models overlay the user's scan. What the stages learn about the frame
travels in a ``frame`` artifact (``frame.json``, the latest one wins):

* ``metric_from_input`` (4, 4): the unit scale (mm/cm → m) found by ``denoise`` (identity in metres),
  with the decision itself under ``units`` (input unit, how it was decided, the detected unit,
  the scale; :func:`latest_units`); the export stage writes everything in metres with it;
* ``gravity_from_input`` (4, 4): input → gravity frame (Z up, metres, floor at Z = 0) found by
  ``support``; absent before it (and in pipelines without it: then the input's Z is taken as up).

Outputs (fixed names in each stage folder):

* denoise: ``cloud.npz`` (kept points), ``frame.json``;
* support: ``cloud.npz`` (floor, walls and ceiling removed), ``frame.json`` (planes too);
* segment: ``objects/<NN>.npz`` per instance and ``objects.json``;
* canonicalise: ``objects.json`` with each object's ``world_from_object`` (canonical → input frame,
  yaw 0: the pose stage turns it).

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
from scan2cad_jrd.frontend.segment import SegmentConfig
from scan2cad_jrd.frontend.support import SupportConfig
from scan2cad_jrd.frontend.units import UnitsConfig
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.pipeline.artifacts import ObjectEntry, read_cloud, read_objects, write_cloud, write_objects
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.objects import OBJECTS_FILE, write_object_clouds
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.structures._checks import as_array

FRAME_FORMAT = "scan2cad-frame/1"
FRAME_FILE = "frame.json"
UNITS_KEY = "units"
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


def latest_frame(inputs: StageInputs) -> ScanFrame:
    """The frame of the most recent upstream ``frame`` output, or the identity when none ran."""
    if not any("frame" in r.outputs for r in inputs.upstream.values()):
        return IDENTITY_FRAME
    return read_frame(inputs.latest("frame")[1])


def latest_units(inputs: StageInputs) -> Optional[Dict[str, Any]]:
    """The unit decision of the most recent upstream ``frame`` that records one (the denoise
    stage's :meth:`~scan2cad_jrd.frontend.units.UnitsResult.to_json`), or None when none does."""
    for name in reversed(list(inputs.upstream)):
        path = inputs.upstream[name].outputs.get("frame")
        if path is None:
            continue
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise InputError(f"not a scan frame file ({e})", path) from e
        if isinstance(doc, dict) and isinstance(doc.get(UNITS_KEY), dict):
            return dict(doc[UNITS_KEY])
    return None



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
class DenoiseStageConfig:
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


class DenoiseStage(Stage):
    """Units, voxel downsampling and outlier removal (see the module docstring)."""

    name = "denoise"
    version = 2
    Config = DenoiseStageConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: DenoiseStageConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.denoise import denoise
        from scan2cad_jrd.frontend.units import resolve_units

        cloud = _latest_cloud(inputs)
        if len(cloud) < config.min_points:
            raise _too_few(inputs, len(cloud), config.min_points)
        units = resolve_units(cloud, config.units)
        frame = ScanFrame(units.metric_from_input, None)
        res = denoise(_metric(cloud, frame), config.filter)
        if len(res.kept_index) < config.min_points:
            raise StageError(self.name, f"denoising left {len(res.kept_index)} of {len(cloud)} points "
                             f"(need at least {config.min_points}); counts {res.counts}", item=inputs.item.name)
        out = write_cloud(workspace.dir / "cloud.npz", cloud.select(res.kept_index))
        fr = write_frame(workspace.dir / FRAME_FILE, frame, {UNITS_KEY: units.to_json()})
        warnings = [*units.warnings, *res.warnings]
        summary = {"counts": dict(res.counts), "voxel_size": res.voxel_size, "units_scale": units.scale,
                   "input_unit": units.input_unit, "detected_unit": units.detected_unit, "warnings": warnings}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- support


@dataclass(frozen=True)
class SupportStageConfig:
    """detect : floor, wall and ceiling detection (``[stages.support.detect]``, a
    :class:`~scan2cad_jrd.frontend.support.SupportConfig`, metres and degrees);
    margin : removal band around floor, walls and ceiling; 0 uses the noise-adaptive bands of the
        detection (or its threshold); min_points : fewer points left after the removal is "no object".
    """

    detect: SupportConfig = SupportConfig()
    margin: float = 0.0
    min_points: int = 10

    def __post_init__(self) -> None:
        if self.margin < 0 or self.min_points < 1:
            raise ValueError(f"margin must be >= 0 and min_points >= 1, got {self.margin}, {self.min_points}")


def _plane_list(planes) -> List[List[float]]:
    return [np.asarray(p, np.float64).round(9).tolist() for p in planes]


class SupportStage(Stage):
    """Gravity frame from the floor (or table top), floor/wall/ceiling points removed."""

    name = "support"
    version = 1
    Config = SupportStageConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: SupportStageConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.support import find_support, remove_support

        cloud = _latest_cloud(inputs)
        frame = latest_frame(inputs)
        metric = _metric(cloud, frame)
        sup = find_support(metric, config.detect)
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
                  "ceiling_plane_metric": None if sup.ceiling_plane is None else _plane_list([sup.ceiling_plane])[0]}
        fr = write_frame(workspace.dir / FRAME_FILE, ScanFrame(frame.metric_from_input, gravity), {"support": planes})
        summary = {"support_kind": sup.support_kind, "method": sup.method, "n_walls": len(sup.wall_planes),
                   "n_tables": len(sup.table_planes), "ceiling": sup.ceiling_plane is not None,
                   "n_points_in": len(cloud), "n_points_kept": n_left, "warnings": list(sup.warnings)}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- segment


@dataclass(frozen=True)
class SegmentStageConfig:
    """cluster : instance clustering (``[stages.segment.cluster]``, a
    :class:`~scan2cad_jrd.frontend.segment.SegmentConfig`, metres, gravity frame);
    instance_attribute : when the cloud carries this per-point attribute, its labels (>= 0) are the
        instances (those with at least ``cluster.min_cluster_points`` points) and clustering is
        skipped; "" (default) always clusters.
    """

    cluster: SegmentConfig = SegmentConfig()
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
        seg_cloud = PointCloud(apply_transform(up, cloud.points), attributes=dict(cloud.attributes), units="m")
        attr = config.instance_attribute
        if attr and attr in cloud.attributes:
            seg = instances_from_attribute(seg_cloud, attr)
            min_points = config.cluster.min_cluster_points
            keep = [i for i, idx in enumerate(seg.instances) if len(idx) >= min_points]
            instances, ids = [seg.instances[i] for i in keep], [seg.ids[i] for i in keep]
            if len(keep) < len(seg.instances):
                seg.warnings.append(f"{len(seg.instances) - len(keep)} labelled instance(s) with fewer than "
                                    f"min_cluster_points={min_points} points dropped")
            method = f"attribute:{attr}"
        else:
            seg = segment_instances(seg_cloud, config.cluster)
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
    """min_points : objects with fewer points are dropped with a warning (the model needs a shape)."""

    min_points: int = 30

    def __post_init__(self) -> None:
        if self.min_points < 3:
            raise ValueError(f"min_points must be >= 3, got {self.min_points}")


class CanonicaliseStage(Stage):
    """Each object's canonical frame: gravity up, bbox centre at 0, unit diagonal, yaw 0."""

    name = "canonicalise"
    version = 1
    Config = CanonicaliseConfig

    def run(self, inputs: StageInputs, config: CanonicaliseConfig, workspace) -> StageResult:
        from scan2cad_jrd.frontend.objects import canonicalize

        _, objects_path = inputs.latest("objects")
        entries = read_objects(objects_path)
        up = latest_frame(inputs).up_frame_from_input
        out: List[ObjectEntry] = []
        warnings: List[str] = []
        diagonals: Dict[str, float] = {}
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
            out.append(ObjectEntry(e.instance, e.points, obj.world_from_canonical, e.category))
            diagonals[str(e.instance)] = round(float(obj.normalization.scale), 6)
        if not out:
            raise StageError(self.name, "no object found" + (f" ({'; '.join(warnings[:3])})" if warnings else ""),
                             item=inputs.item.name)
        path = write_objects(workspace.dir / OBJECTS_FILE, out)
        summary = {"n_objects": len(out), "n_dropped": len(entries) - len(out), "diagonal": diagonals,
                   "warnings": warnings}
        return StageResult(outputs={"objects": path}, summary=summary)


def register_stages(registry) -> None:
    for cls in (DenoiseStage, SupportStage, SegmentStage, CanonicaliseStage):
        registry.register(cls)
