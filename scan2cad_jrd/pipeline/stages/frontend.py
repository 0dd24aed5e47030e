"""Front-end stages: ``denoise``, ``support``, ``segment``, ``canonicalise`` — one stage per step of
the front-end chain (:mod:`scan2cad_jrd.frontend.process`: the steps, their order and configs); each
stage reads the previous artifacts, calls its step and writes fixed file names.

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
* support: ``cloud.npz`` (floor, walls and ceiling removed), ``frame.json`` (planes too, and the
  support surfaces: the floor's height map and the table tops, gravity frame);
* segment: ``objects/<NN>.npz`` per instance and ``objects.json`` (with a ``faces`` output
  upstream, the read stage's mesh scan, the mesh's triangles are segmented where DBSCAN makes a
  cluster too large for one object (``oversize_mesh_fallback``, default) or everywhere
  (``mesh_segmentation``): the cloud's points are found among the read cloud's vertices by position);
* canonicalise: ``objects.json`` with each object's ``world_from_object`` (canonical → input frame,
  yaw 0: the pose stage turns it) and the surface it stands on (``support_kind``, ``support_z``,
  ``support_gap``, gravity frame; :mod:`scan2cad_jrd.frontend.object_support`).

Nothing left to work on (all points removed, no instance found, every object too small) is a
StageError ("no object found"), so the item fails alone.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError, PathLike, StageError
from scan2cad_jrd.frontend.object_support import SupportSurfaces, object_support, support_surfaces
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.frontend.process import (
    IDENTITY_FRAME,
    CanonicaliseStepConfig,
    DenoiseStepConfig,
    ScanFrame,
    ScanMesh,
    SegmentStepConfig,
    SupportStepConfig,
    canonicalise_step,
    denoise_step,
    in_metres,
    segment_step,
    support_step,
)
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.pipeline.artifacts import ObjectEntry, read_cloud, read_faces, read_objects, write_cloud, write_objects
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.objects import OBJECTS_FILE, write_object_clouds
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.structures._checks import as_array

FRAME_FORMAT = "scan2cad-frame/1"
FRAME_FILE = "frame.json"
UNITS_KEY = "units"
SCAN_KINDS = frozenset({"scan", "photos"})


# ------------------------------------------------------------------------------------ frame artifact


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


def latest_units(inputs: StageInputs) -> Optional[Dict[str, Any]]:
    """The unit decision of the most recent upstream ``frame`` that records one (the denoise
    stage's :meth:`~scan2cad_jrd.frontend.units.UnitsResult.to_json`), or None when none does."""
    for name in reversed(list(inputs.upstream)):
        path = inputs.upstream[name].outputs.get("frame")
        if path is None:
            continue
        doc = _frame_doc(Path(path))
        if isinstance(doc.get(UNITS_KEY), dict):
            return dict(doc[UNITS_KEY])
    return None


def _frame_doc(path: Path) -> Dict[str, Any]:
    """The JSON content of the scan frame file ``path`` ({} when it is not an object); InputError
    when it cannot be read or parsed."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise InputError(f"not a scan frame file ({e})", path) from e
    return doc if isinstance(doc, dict) else {}


def _latest_support_record(inputs: StageInputs) -> Dict[str, Any]:
    """The ``support`` record of the most recent upstream ``frame`` output (the support stage's),
    or {} when no frame records one."""
    if not any("frame" in r.outputs for r in inputs.upstream.values()):
        return {}
    support = _frame_doc(inputs.latest("frame")[1]).get("support")
    return support if isinstance(support, dict) else {}


def latest_support_kind(inputs: StageInputs) -> Optional[str]:
    """The support kind ("floor", "table", "none") the most recent upstream ``frame`` records (the
    support stage's), or None when no frame records one."""
    kind = _latest_support_record(inputs).get("support_kind")
    return kind if isinstance(kind, str) else None


def latest_wall_count(inputs: StageInputs) -> int:
    """How many wall planes the support stage found (its most recent ``frame``; 0 when none ran)."""
    walls = _latest_support_record(inputs).get("wall_planes_metric")
    return len(walls) if isinstance(walls, list) else 0


def _too_few(item: StageInputs, n: int, need: int) -> InputError:
    return InputError(f"the scan has {n} points (need at least {need})", item.item.root)


def _latest_cloud(inputs: StageInputs) -> PointCloud:
    return read_cloud(inputs.latest("cloud")[1])


# ------------------------------------------------------------------------------------------- denoise


class DenoiseStage(Stage):
    """Units, voxel downsampling and outlier removal (:func:`~scan2cad_jrd.frontend.process.denoise_step`)."""

    name = "denoise"
    version = 2
    Config = DenoiseStepConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: DenoiseStepConfig, workspace) -> StageResult:
        cloud = _latest_cloud(inputs)
        if len(cloud) < config.min_points:
            raise _too_few(inputs, len(cloud), config.min_points)
        step = denoise_step(cloud, config)
        units, res = step.units, step.result
        if len(res.kept_index) < config.min_points:
            raise StageError(self.name, f"denoising left {len(res.kept_index)} of {len(cloud)} points "
                             f"(need at least {config.min_points}); counts {res.counts}", item=inputs.item.name)
        out = write_cloud(workspace.dir / "cloud.npz", cloud.select(res.kept_index))
        fr = write_frame(workspace.dir / FRAME_FILE, step.frame, {UNITS_KEY: units.to_json()})
        summary = {"counts": dict(res.counts), "voxel_size": res.voxel_size, "units_scale": units.scale,
                   "input_unit": units.input_unit, "detected_unit": units.detected_unit, "warnings": step.warnings}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- support


def _plane_list(planes) -> List[List[float]]:
    return [np.asarray(p, np.float64).round(9).tolist() for p in planes]


class SupportStage(Stage):
    """Gravity frame from the floor (or table top), floor/wall/ceiling points removed
    (:func:`~scan2cad_jrd.frontend.process.support_step`)."""

    name = "support"
    version = 2
    Config = SupportStepConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: SupportStepConfig, workspace) -> StageResult:
        cloud = _latest_cloud(inputs)
        step = support_step(cloud, latest_frame(inputs), config)
        sup = step.support
        n_left = len(step.removal.kept_index)
        if n_left < config.min_points:
            raise StageError(self.name, f"no object found: {len(cloud) - n_left} of {len(cloud)} points lie on the "
                             f"{sup.support_kind if sup.support_kind != 'none' else 'support'}, walls or ceiling",
                             item=inputs.item.name)
        out = write_cloud(workspace.dir / "cloud.npz", cloud.select(step.removal.kept_index))
        planes = {"support_kind": sup.support_kind, "method": sup.method, "up_metric": sup.up.round(9).tolist(),
                  "floor_plane_metric": None if sup.floor_plane is None else _plane_list([sup.floor_plane])[0],
                  "wall_planes_metric": _plane_list(sup.wall_planes), "table_planes_metric": _plane_list(sup.table_planes),
                  "ceiling_plane_metric": None if sup.ceiling_plane is None else _plane_list([sup.ceiling_plane])[0],
                  "surfaces": support_surfaces(sup, in_metres(cloud, latest_frame(inputs)).points).to_json()}
        fr = write_frame(workspace.dir / FRAME_FILE, step.frame, {"support": planes})
        summary = {"support_kind": sup.support_kind, "method": sup.method, "n_walls": len(sup.wall_planes),
                   "n_tables": len(sup.table_planes), "ceiling": sup.ceiling_plane is not None,
                   "n_points_in": len(cloud), "n_points_kept": n_left, "warnings": list(sup.warnings)}
        return StageResult(outputs={"cloud": out, "frame": fr}, summary=summary)


# ------------------------------------------------------------------------------------------- segment


def scan_mesh(inputs: StageInputs, cloud: PointCloud) -> Optional[ScanMesh]:
    """The triangles of the item's mesh scan over ``cloud`` (a subset of the points of the stage
    that wrote ``faces``), or None when no upstream stage wrote ``faces`` or ``cloud`` has points
    that are not among those vertices (found by exact position)."""
    stage = next((n for n in reversed(list(inputs.upstream)) if "faces" in inputs.upstream[n].outputs), None)
    if stage is None:
        return None
    outputs = inputs.upstream[stage].outputs
    if "cloud" not in outputs:
        return None
    base = read_cloud(outputs["cloud"])
    faces = read_faces(outputs["faces"], len(base))
    if len(cloud) == 0:
        return ScanMesh(base.points, faces, base.colors, np.zeros(0, np.int64))
    dist, index = cKDTree(base.points).query(cloud.points, k=1)
    if float(dist.max()) > 1e-9 * max(1.0, float(np.abs(base.points).max())):
        return None
    return ScanMesh(base.points, faces, base.colors, index.astype(np.int64))


class SegmentStage(Stage):
    """Object instances of the support-free cloud (DBSCAN + split of merged clusters, or labels;
    :func:`~scan2cad_jrd.frontend.process.segment_step`)."""

    name = "segment"
    version = 2
    Config = SegmentStepConfig
    kinds = SCAN_KINDS

    def run(self, inputs: StageInputs, config: SegmentStepConfig, workspace) -> StageResult:
        cloud = _latest_cloud(inputs)
        frame = latest_frame(inputs)
        mesh = scan_mesh(inputs, cloud) if config.mesh_segmentation or config.oversize_mesh_fallback else None
        step = segment_step(cloud, frame, config, mesh, latest_support_kind(inputs))
        seg, instances = step.result, step.instances
        warnings = list(step.warnings)
        if config.mesh_segmentation and mesh is None:
            warnings.append("mesh_segmentation is on but the scan is no mesh read as its vertices: DBSCAN used")
        if frame.gravity_from_input is None:
            warnings.append("no support stage ran: the input's Z axis is taken as up")
        if not instances:
            raise StageError(self.name, f"no object found among {len(cloud)} points"
                             + (f" ({'; '.join(warnings[:2])})" if warnings else ""), item=inputs.item.name)
        out = write_object_clouds(workspace, cloud, instances, step.ids)
        sizes = [np.ptp(step.cloud.points[i], axis=0).round(4).tolist() for i in instances]
        summary = {"n_objects": len(instances), "method": step.method, "n_points": [int(len(i)) for i in instances],
                   "extents_m": sizes, "n_split": seg.n_split, "n_merged": seg.n_merged, "warnings": warnings}
        return StageResult(outputs={"objects": out}, summary=summary)


# -------------------------------------------------------------------------------------- canonicalise


class CanonicaliseStage(Stage):
    """Each object's canonical frame: gravity up, bbox centre at 0, unit diagonal, yaw 0
    (:func:`~scan2cad_jrd.frontend.process.canonicalise_step`)."""

    name = "canonicalise"
    version = 2
    Config = CanonicaliseStepConfig

    def run(self, inputs: StageInputs, config: CanonicaliseStepConfig, workspace) -> StageResult:
        _, objects_path = inputs.latest("objects")
        entries = read_objects(objects_path)
        step = canonicalise_step([e.read_points(inputs.item_dir).points for e in entries], latest_frame(inputs),
                                 config, names=[e.instance for e in entries])
        kept = [entries[i] for i in step.kept]
        out = [ObjectEntry(e.instance, e.points, obj.world_from_canonical, e.category)
               for e, obj in zip(kept, step.objects)]
        frame = latest_frame(inputs)
        surfaces = read_support_surfaces(inputs.latest("frame")[1]) if frame.gravity_from_input is not None else None
        supports: Dict[str, Optional[Dict[str, Any]]] = {}
        if surfaces is not None:
            up = frame.up_frame_from_input
            for k, (e, obj) in enumerate(zip(kept, step.objects)):
                sup = object_support(apply_transform(up, e.read_points(inputs.item_dir).points), surfaces,
                                     config.support_tolerance)
                if sup.kind != "none":
                    out[k] = ObjectEntry(e.instance, e.points, obj.world_from_canonical, e.category,
                                         sup.kind, sup.z, sup.gap)
                    supports[str(e.instance)] = {"kind": sup.kind, "z": round(sup.z, 4), "gap": round(sup.gap, 4)}
                else:
                    supports[str(e.instance)] = None
        if not out:
            why = f" ({'; '.join(step.warnings[:3])})" if step.warnings else ""
            raise StageError(self.name, "no object found" + why, item=inputs.item.name)
        path = write_objects(workspace.dir / OBJECTS_FILE, out)
        diagonals = {str(e.instance): round(float(obj.normalization.scale), 6) for e, obj in zip(kept, step.objects)}
        summary = {"n_objects": len(out), "n_dropped": len(entries) - len(out), "diagonal": diagonals,
                   "support": supports, "warnings": step.warnings}
        return StageResult(outputs={"objects": path}, summary=summary)


def register_stages(registry) -> None:
    for cls in (DenoiseStage, SupportStage, SegmentStage, CanonicaliseStage):
        registry.register(cls)
