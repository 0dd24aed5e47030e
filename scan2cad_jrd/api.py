"""The Python API: scan-to-CAD in memory, files only when asked.

Every function here is also importable from the package top level (``import scan2cad_jrd as s2c``)::

    model = s2c.load_model()                       # the bundled model (or a trained file)
    db = s2c.load_database(model=model)            # the database it was trained with (cached)
    result = s2c.process_scan(points, model=model, database=db)   # points: (N, 3) metres, Z up
    found = [(o.result.category, o.result.source_id, o.result.confidence) for o in result.objects]
    s2c.export(result, "out/room")                 # scene.glb, objects/..., scan2cad.json, result.json

* :func:`load_model` / :func:`load_database` — load once, pass to every call.
* :func:`fit_objects` — already separated objects (a list of (K_i, 3) point arrays) → fitted
  CAD models: retrieval, yaw search and deformation (:class:`~scan2cad_jrd.models.fitting.Fitter`).
* :func:`process_scan` — a whole scan: the front-end (units, denoise, floor, instances, canonical
  frames: :func:`scan2cad_jrd.frontend.process_scan`) then the model steps the default pipeline
  runs (yaw search, test-time fit of the top candidates, confidence).
* :func:`export` — the deliverables of a result, written by the same code as ``scan2cad run``'s
  export stage (:func:`scan2cad_jrd.export.item.export_item`).
* :func:`fit_image` / :func:`export_image_fit` — one picture of an object → the retrieved and
  deformed CAD source (an image model: ``scan2cad train image_small``), its meshes written by the
  export stage's mesh writer (canonical frame: an image has no scale).

Results are :class:`ScanResult` (frozen dataclasses holding numpy arrays); nothing is written until
:func:`export`. Bad input raises :class:`~scan2cad_jrd.errors.InputError` saying which argument and why.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np
from PIL import Image

from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.export.item import ExportConfig, ExportObject, export_item, write_item_result
from scan2cad_jrd.export.meshes import export_object_meshes
from scan2cad_jrd.frontend.process import FrontendConfig, FrontendResult
from scan2cad_jrd.frontend.process import process_scan as frontend_process_scan
from scan2cad_jrd.frontend.units import UNIT_TO_METRES
from scan2cad_jrd.models.confidence import ConfidenceConfig, scan_size_warning
from scan2cad_jrd.io.atomic import atomic_path, write_json_atomic
from scan2cad_jrd.models.fit_object import FitObject
from scan2cad_jrd.models.fitting import Fitter, FittingConfig
from scan2cad_jrd.models.image_fit import ImageFit
from scan2cad_jrd.models.image_fit import fit_image as _fit_image
from scan2cad_jrd.models.loading import LoadedModel
from scan2cad_jrd.models.loading import load_model as _load_model
from scan2cad_jrd.models.test_time_fit import TestTimeFitConfig
from scan2cad_jrd.structures import ObjectResult, PointCloud

ModelLike = Union[LoadedModel, PathLike, None]
DatabaseLike = Union[SourceDatabase, PathLike, None]

#: the model steps of the default pipeline (``pose`` then ``refine``: test-time fit and confidence)
PIPELINE_FITTING = FittingConfig(test_time_fit=TestTimeFitConfig(), confidence=ConfidenceConfig())


@dataclass(frozen=True, eq=False)
class FittedObject:
    """One object and the CAD model fitted to it.

    instance : the object's id; points : (K, 3) float64 its points in the input frame and units;
    result : the fit (:class:`~scan2cad_jrd.structures.ObjectResult`: ``source_id``, ``category``,
    ``part_parameters`` (P, 6) canonical part boxes, ``world_from_object`` (4, 4) canonical →
    input frame, ``fit`` figures, ``confidence``, ``match``, ``runners_up``).
    """

    instance: int
    points: np.ndarray
    result: ObjectResult


@dataclass(frozen=True, eq=False)
class ScanResult:
    """The fitted objects of one scan, in memory.

    name : the scan's name (the item name in ``result.json``); objects : the fitted objects;
    database : the source database the results' ``source_id`` s come from (what :func:`export`
    reads the meshes from); metric_from_input : (4, 4) float64 the unit scale input → metres
    (identity for metres); gravity_from_input : (4, 4) float64 input → gravity frame (Z up, metres,
    floor at 0), or None when unknown; units : the units record of ``result.json`` (``units`` of
    the export, ``input_units``, ``units_decided_by``, ``detected_units``, ``scale_to_metres``);
    warnings : what the front-end and the fit noticed; frontend : the front-end's own result
    (:func:`process_scan` only, else None).
    """

    name: str
    objects: Tuple[FittedObject, ...]
    database: SourceDatabase = field(repr=False)
    metric_from_input: np.ndarray = field(default_factory=lambda: np.eye(4))
    gravity_from_input: Optional[np.ndarray] = None
    units: Dict[str, Any] = field(default_factory=lambda: {"units": "m", "input_units": "m",
                                                             "units_decided_by": "assumed", "detected_units": None,
                                                             "scale_to_metres": 1.0})
    warnings: Tuple[str, ...] = ()
    frontend: Optional[FrontendResult] = field(default=None, repr=False)

    @property
    def results(self) -> Tuple[ObjectResult, ...]:
        """Every object's :class:`~scan2cad_jrd.structures.ObjectResult`, in order."""
        return tuple(o.result for o in self.objects)


# ---------------------------------------------------------------------------------------- loading


def load_model(path: Optional[PathLike] = None, device: str = "cpu") -> LoadedModel:
    """The model file ``path`` (None: the bundled model) in eval mode on ``device``.

    Raises InputError naming the file when it is missing or not a model file.
    """
    return _load_model(path, device=device)


def load_database(path: Optional[PathLike] = None, *, model: ModelLike = None,
                  cache_dir: Optional[PathLike] = None) -> SourceDatabase:
    """The source database file ``path`` (written by ``scan2cad db build``), or with ``path``
    None the database ``model`` (default: the bundled model) was trained with — for the bundled
    model the procedural default database, built into the cache (``cache_dir``, default
    ``$SCAN2CAD_CACHE`` or ``~/.cache/scan2cad_jrd``) on first use (about a minute) and reused.

    Raises InputError naming the file when it is missing or not a source database.
    """
    if path is not None:
        return SourceDatabase.open(Path(path))
    return _model(model).recorded_database(cache_dir)


def _model(model: ModelLike) -> LoadedModel:
    if isinstance(model, LoadedModel):
        return model
    if model is not None and not isinstance(model, (str, Path)):
        raise InputError(f"model must be a LoadedModel (load_model()), a path or None, got {type(model).__name__}")
    return _load_model(model)


def _database(database: DatabaseLike, model: LoadedModel) -> SourceDatabase:
    if isinstance(database, SourceDatabase):
        return database
    if database is not None and not isinstance(database, (str, Path)):
        raise InputError(f"database must be a SourceDatabase (load_database()), a path or None, "
                         f"got {type(database).__name__}")
    return load_database(database, model=model)


# ---------------------------------------------------------------------------------------- inputs


def as_points(points: Any, what: str = "points", min_points: int = 1) -> np.ndarray:
    """``points`` as a (N, 3) float64 array of finite numbers with N >= ``min_points``; InputError
    naming ``what`` and the problem otherwise."""
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as e:
        raise InputError(f"{what} must be an (N, 3) array of numbers ({e})") from e
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InputError(f"{what} must be an (N, 3) array of numbers, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {arr.shape}")
    if len(arr) < min_points:
        raise InputError(f"{what} needs at least {min_points} point(s), got {len(arr)}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise InputError(f"{what} holds {int((~np.isfinite(arr)).any(axis=1).sum())} non-finite point(s)")
    return arr


def _transform(matrix: Any, what: str) -> Optional[np.ndarray]:
    if matrix is None:
        return None
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise InputError(f"{what} must be a finite (4, 4) matrix, got shape {m.shape}")
    return m


# ---------------------------------------------------------------------------------------- fitting


def fit_objects(points_list: Sequence[Any], *, model: ModelLike = None, database: DatabaseLike = None,
                config: Optional[FittingConfig] = None, gravity_from_scan: Any = None,
                categories: Optional[Sequence[Optional[str]]] = None, name: str = "objects") -> ScanResult:
    """Fit a CAD model to each already separated object.

    points_list : a sequence of (K_i, 3) float arrays (K_i >= 3), one per object, in one scan frame
        whose Z is up (metres when ``gravity_from_scan`` is given);
    model : a :class:`~scan2cad_jrd.models.loading.LoadedModel`, a model file, or None (the bundled one);
    database : a :class:`~scan2cad_jrd.database.store.SourceDatabase`, a database file, or None (the
        one the model records);
    config : :class:`~scan2cad_jrd.models.fitting.FittingConfig` (None: its defaults — top-5
        retrieval, yaw search, deformation, confidence; ``PIPELINE_FITTING`` adds the test-time fit);
    gravity_from_scan : (4, 4) scan → gravity frame (Z up, metres, floor at 0), or None: unknown
        (then no support term and no size check);
    categories : per object a category hint ("chair", ...) or None;
    name : the result's name.

    Returns a :class:`ScanResult` (objects in input order, instance = list position). Raises
    InputError for a bad argument (which one, and why).
    """
    if isinstance(points_list, np.ndarray) or isinstance(points_list, (str, bytes)):
        raise InputError("points_list must be a list of (K, 3) arrays, one per object (for one object: [points])")
    try:
        items = list(points_list)
    except TypeError as e:
        raise InputError(f"points_list must be a list of (K, 3) arrays, got {type(points_list).__name__}") from e
    if not items:
        raise InputError("points_list holds no objects")
    if categories is not None and len(categories) != len(items):
        raise InputError(f"categories has {len(categories)} entries for {len(items)} objects")
    if config is not None and not isinstance(config, FittingConfig):
        raise InputError(f"config must be a FittingConfig, got {type(config).__name__}")
    gravity = _transform(gravity_from_scan, "gravity_from_scan")
    pts = [as_points(p, f"points_list[{i}]", min_points=3) for i, p in enumerate(items)]
    loaded = _model(model)
    db = _database(database, loaded)
    objs = [FitObject.from_points(p, gravity, instance=i, category=None if categories is None else categories[i])
            for i, p in enumerate(pts)]
    results = Fitter(loaded, db, config or FittingConfig()).fit_many(objs)
    fitted = tuple(FittedObject(i, p, r) for i, (p, r) in enumerate(zip(pts, results)))
    return ScanResult(name, fitted, db, np.eye(4), gravity, warnings=tuple(_size_warning(results)))


def _size_warning(results: Sequence[ObjectResult]) -> list:
    w = scan_size_warning([r.fit.get("size_d2_best", float("nan")) for r in results])
    return [w] if w else []


def process_scan(points: Union[PointCloud, Any], *, model: ModelLike = None, database: DatabaseLike = None,
                 frontend: FrontendConfig = FrontendConfig(), fitting: FittingConfig = PIPELINE_FITTING,
                 units: Optional[str] = None, name: str = "scan") -> ScanResult:
    """Find and fit every object of one scan, in memory.

    points : a :class:`~scan2cad_jrd.structures.PointCloud`, or an (N, 3) float array (Z up);
    units : the unit of a bare array ("m", "cm", "mm"; None: detected from the extent, metres
        assumed when nothing fits) — a PointCloud keeps its own;
    model, database : as in :func:`fit_objects`; frontend : the front-end's steps
    (:class:`~scan2cad_jrd.frontend.process.FrontendConfig`); fitting : the model steps (default
    ``PIPELINE_FITTING``: what ``scan2cad run`` does); name : the result's name.

    Returns a :class:`ScanResult` whose objects' points and ``world_from_object`` are in the input
    frame and units (``metric_from_input`` scales them to metres); a scan where nothing was found
    gives no objects and says why in ``warnings``. Raises InputError for a bad argument.
    """
    if isinstance(points, PointCloud):
        cloud = points
    else:
        if units is not None and units not in UNIT_TO_METRES:
            raise InputError(f"units must be one of {sorted(UNIT_TO_METRES)} or None, got {units!r}")
        cloud = PointCloud(as_points(points, "points"), units=units or "m")
    if not isinstance(frontend, FrontendConfig):
        raise InputError(f"frontend must be a FrontendConfig, got {type(frontend).__name__}")
    if not isinstance(fitting, FittingConfig):
        raise InputError(f"fitting must be a FittingConfig, got {type(fitting).__name__}")
    loaded = _model(model)
    db = _database(database, loaded)
    fe = frontend_process_scan(cloud, frontend)
    frame = fe.frame
    gravity, support = (frame.gravity_from_input, 0.0) if frame.gravity_from_input is not None \
        else (frame.metric_from_input, None)
    objs = [FitObject(cloud.points[o.instance_index], o.world_from_canonical, i, gravity_from_world=gravity,
                      support_height=support) for i, o in enumerate(fe.objects)]
    results = Fitter(loaded, db, fitting).fit_many(objs) if objs else []
    fitted = tuple(FittedObject(i, o.points, r) for i, (o, r) in enumerate(zip(objs, results)))
    u = fe.units
    record = {"units": "m", "input_units": u.input_unit, "units_decided_by": u.decided_by,
              "detected_units": u.detected_unit, "scale_to_metres": float(u.scale)}
    return ScanResult(name, fitted, db, np.asarray(frame.metric_from_input, np.float64),
                      None if frame.gravity_from_input is None else np.asarray(frame.gravity_from_input, np.float64),
                      record, tuple(fe.warnings) + tuple(_size_warning(results)), fe)


# ---------------------------------------------------------------------------------------- export


def export(result: ScanResult, folder: PathLike, config: ExportConfig = ExportConfig()) -> Dict[str, Path]:
    """Write ``result``'s deliverables into ``folder`` (created when missing) with the pipeline's
    export code: per object its meshes (GLB, PLY, OBJ with a group per part, watertight union),
    scan points and record, the scene GLB, ``scan2cad.json``, ``cad/`` and ``result.json`` —
    everything in metres (see :mod:`scan2cad_jrd.export.item`).

    Returns role → written file (``result``, ``scene``, ``scan2cad``, ``object_<instance>``).
    Raises InputError when ``result`` is not a ScanResult, has no objects or ``folder`` is a file.
    """
    if not isinstance(result, ScanResult):
        raise InputError(f"export expects a ScanResult (from process_scan or fit_objects), got {type(result).__name__}")
    if not result.objects:
        raise InputError(f"the result {result.name!r} holds no objects to export"
                         + (f" ({'; '.join(result.warnings)})" if result.warnings else ""))
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError("export folder is a file", out)
    out.mkdir(parents=True, exist_ok=True)
    in_units = str(result.units.get("input_units") or "m")
    objects = [ExportObject(o.instance, PointCloud(o.points, units=in_units), o.result) for o in result.objects]
    units = {**result.units, "export_from_input": np.asarray(result.metric_from_input).tolist()}
    exported = export_item(out, result.name, objects, result.database, export_from_input=result.metric_from_input,
                           units=units, config=config)
    outputs = dict(exported.outputs)
    outputs["result"] = write_item_result(out, result.name, exported, units, list(result.warnings))
    return outputs


# ---------------------------------------------------------------------------------------- images


def read_image(path: PathLike) -> np.ndarray:
    """The picture at ``path`` as (H, W, 3 or 4) uint8 (InputError naming the file when unreadable)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such image file", p)
    try:
        with Image.open(p) as im:
            return np.asarray(im.convert("RGBA" if "A" in im.getbands() else "RGB"), np.uint8)
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable image ({e})", p) from e


def fit_image(image: Union[PathLike, Any], *, model: ModelLike = None, database: DatabaseLike = None,
              k: int = 5) -> ImageFit:
    """Retrieve and deform a CAD source for one picture of an object.

    image : an image file, or an (H, W, 3|4) uint8 array (the object on a plain background, as the
    model's training renders: :mod:`~scan2cad_jrd.training.image_targets`); model : an image model
    (``target_kind = "image"``; InputError naming the file otherwise); database : its sources (None:
    the one the model records); k : sources retrieved (the best is deformed, the rest are runners-up).
    """
    arr = read_image(image) if isinstance(image, (str, Path)) else image
    loaded = _model(model)
    return _fit_image(loaded, _database(database, loaded), arr, k=k)


def export_image_fit(fit: ImageFit, folder: PathLike, database: DatabaseLike = None, *,
                     model: ModelLike = None) -> Dict[str, Path]:
    """Write ``fit``'s deformed CAD model into ``folder``: ``mesh.glb``, ``mesh.ply``, ``mesh.obj``
    (the export stage's mesh writer, canonical frame: about the unit cube, Z up), ``input.png`` (what
    the model saw) and ``result.json`` (source, category, part boxes or a cage model's deformed cage
    vertices, runners-up). database : where
    the source's meshes come from (None: the one ``model`` records). Returns role → file."""
    if not isinstance(fit, ImageFit):
        raise InputError(f"export_image_fit expects an ImageFit (from fit_image), got {type(fit).__name__}")
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError("export folder is a file", out)
    db = database if isinstance(database, SourceDatabase) else _database(database, _model(model))
    meshes = export_object_meshes(out, db.get(fit.source_id), fit.deformation, np.eye(4))
    png = out / "input.png"
    with atomic_path(png) as tmp:
        Image.fromarray(fit.image).save(tmp, format="PNG")
    record = {"source_id": fit.source_id, "category": fit.category, "distance2": fit.distance2,
              "frame": "canonical (an image gives no scale or pose)",
              "part_parameters": None if fit.part_parameters is None
              else np.asarray(fit.part_parameters, np.float64).round(6).tolist(),
              "deformed_cage": None if fit.cage is None else fit.cage.deformed.round(6).tolist(),
              "runners_up": [{"source_id": s, "distance2": d} for s, d in fit.runners_up],
              "files": {"glb": meshes.glb.name, "ply": meshes.ply.name, "obj": meshes.obj.name, "input": png.name}}
    result = write_json_atomic(out / "result.json", record)
    return {"glb": meshes.glb, "ply": meshes.ply, "obj": meshes.obj, "input": png, "result": result}


__all__ = ["FittedObject", "ScanResult", "PIPELINE_FITTING", "load_model", "load_database", "as_points",
           "fit_objects", "process_scan", "export", "read_image", "fit_image", "export_image_fit", "ImageFit"]
