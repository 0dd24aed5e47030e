"""Model stages: ``retrieve_deform``, ``pose``, ``refine`` — thin adapters over
:class:`scan2cad_jrd.models.fitting.Fitter` on the canonical objects of the front-end.

* ``retrieve_deform`` — :meth:`~scan2cad_jrd.models.fitting.Fitter.retrieve_deform`: top-``k``
  sources per object (the runners-up are recorded), the top-1 deformed; objects of one item batched.
* ``pose`` — :meth:`~scan2cad_jrd.models.fitting.Fitter.pose`: yaw hypotheses scored by the fit of
  the retrieved and deformed source; the object is retrieved and deformed again in the best one.
* ``refine`` — the last model step: the test-time fit
  (:meth:`~scan2cad_jrd.models.fitting.Fitter.test_time_fit`, ``fit_candidates``, on by default;
  a ``test_time_fit`` table holds its settings), the optional direct optimisation (:meth:`~scan2cad_jrd.models.fitting.Fitter.refine`,
  ``one_sided=True``, ``enabled``) and the confidence of every result
  (:meth:`~scan2cad_jrd.models.fitting.Fitter.assess`, ``assess``, on by default: poor fits become
  "no good match" with category "unknown"). The objects carry the support stage's gravity frame
  (floor at 0) and, with ``viewpoint_hint``, a viewpoint above a room scan's centre.

Each reads the latest ``objects`` / ``results`` artifact, calls the library and writes
``results.json`` (:func:`~scan2cad_jrd.pipeline.artifacts.write_results`), read by export and
report. The fit figures are described in :mod:`scan2cad_jrd.models.fitting`.

Resources (:mod:`scan2cad_jrd.pipeline.stages.sources`): ``model`` (``--model``; default the bundled
``assets/default_model.safetensors``) and ``database`` (``--db``; default the database the model
records, for the bundled model the built-in procedural database). Both are loaded once per worker
process; the sources prepared for the model (padded batch, retrieval centres) are kept with the
loaded model.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from scan2cad_jrd.errors import InputError, StageError
from scan2cad_jrd.frontend.units import RELATIVE_UNIT
from scan2cad_jrd.frontend.yaw import YawConfig
from scan2cad_jrd.geometry.direct_optimization import DOConfig
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.models.confidence import ConfidenceConfig
from scan2cad_jrd.models.default import DEFAULT_MODEL
from scan2cad_jrd.models.fit_object import FitObject
from scan2cad_jrd.models.fitting import Fitter, FittingConfig
from scan2cad_jrd.models.test_time_fit import TestTimeFitConfig, scene_viewpoint
from scan2cad_jrd.pipeline.artifacts import ResultEntry, read_cloud, read_objects, read_results, write_results
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.frontend import latest_frame, latest_units, latest_wall_count
from scan2cad_jrd.pipeline.stages.sources import run_database, run_model

RESULTS_FILE = "results.json"


# ------------------------------------------------------------------------------------------ resources


class _ModelResources:
    """Mixin of the model stages: their resources, the bundled model as an input file, the fitter.
    (A mixin, not a Stage subclass: Stage checks every subclass for a ``name``.)"""

    resources = ("model", "database")

    def input_files(self, inputs: StageInputs) -> Dict[str, Path]:
        # the bundled model is the default resource: a retrained file must invalidate finished runs
        if inputs.resources.path("model") is None and DEFAULT_MODEL.is_file():
            return {"default_model": DEFAULT_MODEL}
        return {}

    @staticmethod
    def _fitter(inputs: StageInputs, config: FittingConfig) -> Fitter:
        return Fitter(run_model(inputs.resources), run_database(inputs.resources), config)


def _need_objects(stage: str, item: str, n: int) -> None:
    if n == 0:
        raise StageError(stage, "no object found (no objects reached this stage)", item=item)


def _summary(results: Sequence[ResultEntry], **extra) -> Dict[str, object]:
    return {"n_objects": len(results), "sources": [r.result.source_id for r in results],
            "categories": [r.result.category for r in results],
            "mean_chamfer_scan_to_deformed": float(np.mean([r.result.fit["chamfer_scan_to_deformed"] for r in results])),
            **extra}


def _entries(instances_points, results) -> List[ResultEntry]:
    return [ResultEntry(instance, points, r) for (instance, points), r in zip(instances_points, results)]


# ------------------------------------------------------------------------------------ retrieve_deform


@dataclass(frozen=True)
class RetrieveDeformConfig:
    """k : sources retrieved per object (the best is deformed, the others recorded as runners-up);
    n_points : points per object fed to the model (seeded resample); seed : resampling seed;
    use_category_hints : retrieve only among sources of an object's category hint (pre-segmented
    inputs may name one), when the database has that category."""

    k: int = 5
    n_points: int = 1024
    seed: int = 0
    use_category_hints: bool = True

    def __post_init__(self) -> None:
        self.fitting_config()  # validates

    def fitting_config(self) -> FittingConfig:
        return FittingConfig(k=self.k, n_points=self.n_points, seed=self.seed,
                             use_category_hints=self.use_category_hints, yaw=None)


class RetrieveDeformStage(_ModelResources, Stage):
    """Retrieve the top-k sources and deform the best for every canonical object."""

    name = "retrieve_deform"
    version = 1
    Config = RetrieveDeformConfig

    def run(self, inputs: StageInputs, config: RetrieveDeformConfig, workspace) -> StageResult:
        _, objects_path = inputs.latest("objects")
        entries = read_objects(objects_path)
        _need_objects(self.name, inputs.item.name, len(entries))
        missing = [e.instance for e in entries if e.world_from_object is None]
        if missing:
            raise StageError(self.name, f"objects {missing[:5]} have no canonical frame (run canonicalise first)",
                             item=inputs.item.name)
        fitter = self._fitter(inputs, config.fitting_config())
        objects = [FitObject(e.read_points(inputs.item_dir).points, e.world_from_object, e.instance, e.category)
                   for e in entries]
        results = _entries([(e.instance, e.points) for e in entries], fitter.retrieve_deform(objects))
        out = write_results(workspace.dir / RESULTS_FILE, results)
        return StageResult(outputs={"results": out}, summary=_summary(results))


# ----------------------------------------------------------------------------------------------- pose


@dataclass(frozen=True)
class PoseConfig:
    """yaw : the yaw search (:class:`~scan2cad_jrd.frontend.yaw.YawConfig`: hypotheses, tie
    tolerances, ``max_points`` scored per hypothesis, its subsampling seed; a ``[stages.pose.yaw]``
    table in a pipeline file); k, n_points, seed, use_category_hints : the final retrieval in the
    chosen pose (as in ``retrieve_deform``)."""

    k: int = 5
    n_points: int = 1024
    seed: int = 0
    use_category_hints: bool = True
    yaw: YawConfig = field(default_factory=YawConfig)

    def __post_init__(self) -> None:
        self.fitting_config()  # validates

    def fitting_config(self) -> FittingConfig:
        return FittingConfig(k=self.k, n_points=self.n_points, seed=self.seed,
                             use_category_hints=self.use_category_hints, yaw=self.yaw)


class PoseStage(_ModelResources, Stage):
    """Choose each object's yaw by the fit of its retrieved and deformed source."""

    name = "pose"
    version = 1
    Config = PoseConfig

    def run(self, inputs: StageInputs, config: PoseConfig, workspace) -> StageResult:
        from_stage, results_path = inputs.latest("results")
        entries = read_results(results_path)
        _need_objects(self.name, inputs.item.name, len(entries))
        fitter = self._fitter(inputs, config.fitting_config())
        hints = _category_hints(inputs)
        objects = [FitObject(e.read_points(inputs.item_dir).points, e.result.world_from_object, e.instance,
                             hints.get(e.instance)) for e in entries]
        results = _entries([(e.instance, e.points) for e in entries], fitter.pose(objects))
        out = write_results(workspace.dir / RESULTS_FILE, results)
        summary = _summary(results, yaw_deg=[round(r.result.fit["yaw_deg"], 3) for r in results],
                           ambiguous=[bool(r.result.fit["yaw_ambiguous"]) for r in results], results_from=from_stage)
        return StageResult(outputs={"results": out}, summary=summary)


def _category_hints(inputs: StageInputs) -> Dict[int, Optional[str]]:
    """Instance → the category hint the input gave (latest ``objects`` artifact), if any."""
    if not any("objects" in r.outputs for r in inputs.upstream.values()):
        return {}
    return {e.instance: e.category for e in read_objects(inputs.latest("objects")[1])}


# --------------------------------------------------------------------------------------------- refine


@dataclass(frozen=True)
class RefineConfig:
    """The last model stage: the optional test-time fit, the optional direct optimisation, and the
    fit confidence.

    fit_candidates : run the test-time fit of the top candidates against the scan (pose, part
    boxes, free space, support), on by default: on generated rooms it lowered the median chamfer
    to the complete truth and the yaw error (``benchmarks/results/test_time_fit.md``);
    test_time_fit : its settings (:class:`~scan2cad_jrd.models.test_time_fit.TestTimeFitConfig`);
    enabled : run the direct optimisation (false, the default: pass the results through). One-sided
    DO pulls the boxes onto the seen points only; against the complete truth of generated scans it
    was mixed — it improved 8 of 21 objects with an early checkpoint of the bundled model's training
    and 16 of 25 with a later one, but made wrongly segmented or retrieved objects worse and raised
    the mean chamfer both times (BENCHMARKS.md, "Configuration history") — so the network's
    output is the default;
    steps, lr, alpha, symmetry_weight, tolerance, patience : see
    :class:`~scan2cad_jrd.geometry.direct_optimization.DOConfig` (one-sided chamfer);
    assess : give every result its calibrated confidence and mark poor fits "no good match"
    (category "unknown"; :mod:`scan2cad_jrd.models.confidence`); confidence : that model;
    viewpoint_hint : give objects of room scans a viewpoint above the room's centre for the
    free-space term (:func:`~scan2cad_jrd.models.test_time_fit.scene_viewpoint`) at
    ``viewpoint_height`` metres above the floor (only in a scan whose walls the support stage
    found, and only for an object the room surrounds: single-object scans get none; on the virtual
    scans of real CAD, one object on a floor patch, the guess had made the mesh worse: better than
    Poisson 23 -> 20 of 52, benchmarks/bench_real_cad.py). On by default since 2026-12-17: with the multi-start test-time fit, on 16 + 16
    generated rooms (``benchmarks/calibrate_confidence.py --set refine.viewpoint_hint=true``
    against the same rooms without it) the mesh beat the scan's Poisson surface for 46 of the 87
    found objects against 42, the retrieved category unchanged (53 right of 119 exported); on
    objects cut out by their true labels (``bench_test_time_fit.py``, variant scene_hint) the
    median yaw error 16.1° -> 8.1° and better than Poisson 32 -> 35 of 61. (It had been off since
    the one-start fit, where this guess made fits worse than no free-space term);
    n_points, seed : the object points fitted (seeded resample)."""

    fit_candidates: bool = True
    test_time_fit: TestTimeFitConfig = field(default_factory=TestTimeFitConfig)
    enabled: bool = False
    steps: int = 100
    lr: float = 5e-3
    alpha: float = 1.0
    symmetry_weight: float = 0.0
    tolerance: float = 1e-4
    patience: int = 20
    assess: bool = True
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    viewpoint_hint: bool = True
    viewpoint_height: float = 1.5
    n_points: int = 1024
    seed: int = 0

    def __post_init__(self) -> None:
        self.fitting_config()  # validates the optimiser settings and n_points

    def do_config(self) -> DOConfig:
        return DOConfig(steps=self.steps, lr=self.lr, alpha=self.alpha, symmetry_weight=self.symmetry_weight,
                        tolerance=self.tolerance, patience=self.patience, one_sided=True)

    def fitting_config(self) -> FittingConfig:
        return FittingConfig(k=self.test_time_fit.k, n_points=self.n_points, seed=self.seed, yaw=None,
                             refine=self.do_config() if self.enabled else None,
                             test_time_fit=self.test_time_fit if self.fit_candidates else None,
                             confidence=self.confidence if self.assess else None)

    @property
    def active(self) -> bool:
        return self.enabled or self.fit_candidates or self.assess


def _fit_objects(inputs: StageInputs, entries: Sequence[ResultEntry], height: Optional[float]) -> List[FitObject]:
    """The objects of ``entries`` with what the front-end knows: the gravity frame (floor at 0;
    without a support stage the metric input frame, Z up, and no known support) and, when
    ``height`` is given and the scan is a room (the support stage found a wall), the viewpoint hint
    ``height`` above the room's centre (the latest cloud's bounding box)."""
    frame = latest_frame(inputs)
    units = latest_units(inputs)
    metric = units is None or units.get("input_unit") != RELATIVE_UNIT  # relative scale: no size check
    gravity, support = (frame.gravity_from_input, 0.0) if frame.gravity_from_input is not None \
        else (frame.metric_from_input, None)
    scene = None
    # a room is scanned from inside: only a scan whose walls the support stage found is taken for
    # one (single-object scans on a floor patch passed the footprint test of scene_viewpoint, and
    # the guess made their fits worse: real CAD scans, mesh better than Poisson 23 -> 20 of 52)
    if height is not None and latest_wall_count(inputs) > 0 \
            and any("cloud" in r.outputs for r in inputs.upstream.values()):
        scene = apply_transform(gravity, read_cloud(inputs.latest("cloud")[1]).points)
    out = []
    for e in entries:
        pts = e.read_points(inputs.item_dir).points
        view = None
        if scene is not None and len(scene):
            hint = scene_viewpoint(scene, apply_transform(gravity, pts), height)
            view = None if hint is None else apply_transform(np.linalg.inv(gravity), hint)
        out.append(FitObject(pts, e.result.world_from_object, e.instance, gravity_from_world=gravity,
                             support_height=support, viewpoints=view, metric=metric))
    return out


class RefineStage(_ModelResources, Stage):
    """Test-time fit, direct optimisation and confidence of every object (each optional)."""

    name = "refine"
    version = 2
    Config = RefineConfig

    def run(self, inputs: StageInputs, config: RefineConfig, workspace) -> StageResult:
        from_stage, results_path = inputs.latest("results")
        entries = read_results(results_path)
        _need_objects(self.name, inputs.item.name, len(entries))
        if not config.active:
            out = write_results(workspace.dir / RESULTS_FILE, entries)
            return StageResult(outputs={"results": out}, summary=_summary(entries, enabled=False, results_from=from_stage))
        fitter = self._fitter(inputs, config.fitting_config())
        objects = _fit_objects(inputs, entries, config.viewpoint_height if config.viewpoint_hint else None)
        results = [e.result for e in entries]
        extra: Dict[str, object] = {"enabled": config.enabled, "test_time_fit": config.fit_candidates,
                                    "results_from": from_stage}
        try:
            if config.fit_candidates:
                results = fitter.test_time_fit(objects, results)
                extra["test_time_steps"] = [int(r.fit["test_time_steps"]) for r in results]
            if config.enabled:
                results = fitter.refine(objects, results)
                extra["mean_chamfer_scan_to_deformed_network"] = float(np.mean(
                    [r.fit["chamfer_scan_to_deformed_network"] for r in results]))
                extra["steps"] = [int(r.fit["refine_steps"]) for r in results]
            if config.assess:
                results = fitter.assess(objects, results)
                extra["confidence"] = [round(float(r.confidence), 4) for r in results]
                extra["match"] = [r.match for r in results]
        except InputError as e:
            raise StageError(self.name, e.reason, item=inputs.item.name) from e
        entries_out = _entries([(e.instance, e.points) for e in entries], results)
        out = write_results(workspace.dir / RESULTS_FILE, entries_out)
        return StageResult(outputs={"results": out}, summary=_summary(entries_out, **extra))


def register_stages(registry) -> None:
    for cls in (RetrieveDeformStage, PoseStage, RefineStage):
        registry.register(cls)


__all__ = ["RetrieveDeformConfig", "RetrieveDeformStage", "PoseConfig", "PoseStage", "RefineConfig", "RefineStage"]
