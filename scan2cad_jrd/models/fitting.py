"""Fitting scanned objects with the jointly trained model: the inference API below the pipeline.

One object (or a list of them) in, :class:`~scan2cad_jrd.structures.ObjectResult` out, with the
model and the database loaded once (:class:`Fitter`)::

    fitter = Fitter.from_files()                      # bundled model + the database it records
    result = fitter.fit(points)                       # (K, 3) scan-frame points, Z up
    results = fitter.fit_many([FitObject.from_points(p, gravity_from_scan) for p in objects])

An object (:class:`FitObject`) is its points in the scan frame and its canonical frame at yaw 0
(gravity up, bounding-box centre at 0, unit diagonal: :func:`~scan2cad_jrd.frontend.objects.canonicalize`).
The steps, each usable alone (the pipeline runs them as the stages ``retrieve_deform``, ``pose``
and ``refine``):

* :meth:`Fitter.retrieve_deform` — the object's canonical points (seeded resample to ``n_points``,
  its own stream per instance) → the top-``k`` sources by the retrieval space's egocentric distance
  (restricted to the category hint's sources when the database has that category) → the top-1
  deformed by the deformation network. Objects are batched.
* :meth:`Fitter.pose` — per object, yaw hypotheses (a uniform circle plus the footprint's principal
  axes, :mod:`scan2cad_jrd.frontend.yaw`) scored, the hypotheses of all objects in one batch, by the one-sided
  chamfer scan → deformed top-1 after retrieving and deforming for each (:class:`ModelFitScorer`);
  the best is kept (ties between symmetric views go to the smallest turn) and the object is
  retrieved and deformed again in it.
* :meth:`Fitter.refine` — direct optimisation of the part boxes from the network's output
  (``config.refine``, a :class:`~scan2cad_jrd.geometry.direct_optimization.DOConfig`; one-sided for
  partial scans); the result keeps the network's boxes when DO does not improve the fit.

:meth:`Fitter.fit_many` chains them: pose (or retrieve_deform when ``config.yaw`` is None), then
refine when ``config.refine`` is set. Fit figures are in the canonical frame (unit bounding-box
diagonal of the scanned object): ``retrieval_distance`` (squared egocentric distance of the chosen
source), ``chamfer_scan_to_deformed`` (mean squared distance scan point → deformed source samples),
plus ``yaw_*`` after pose and ``chamfer_scan_to_deformed_network`` / ``refine_steps`` after refine.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Dict, List, NamedTuple, Optional, Sequence

import numpy as np
import torch

from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.errors import DependencyError, InputError, PathLike
from scan2cad_jrd.frontend.objects import canonicalize
from scan2cad_jrd.frontend.yaw import YawConfig, YawResult, estimate_yaws
from scan2cad_jrd.geometry.chamfer import one_sided_chamfer
from scan2cad_jrd.geometry.deform import deform_samples, take_sources
from scan2cad_jrd.geometry.direct_optimization import DOConfig, direct_optimize
from scan2cad_jrd.geometry.free_space import build_depth_maps
from scan2cad_jrd.geometry.transforms import apply_transform, yaw_transform
from scan2cad_jrd.models.confidence import (CategorySizes, ConfidenceConfig, category_sizes, confidence, size_d2,
                                            verdict)
from scan2cad_jrd.models.faiss_index import FaissConfig, FaissIndex
from scan2cad_jrd.models.fit_object import FitObject, ObjectLike, as_fit_objects
from scan2cad_jrd.models.inference import SourceEmbeddings, deform, retrieve
from scan2cad_jrd.models.loading import LoadedModel, PreparedSources, load_model
from scan2cad_jrd.models.test_time_fit import (FitProblem, TestTimeFitConfig, best_in_groups, close_to_best,
                                               evaluate_shapes, fit_pairs, hint_viewpoints, prescreen, problem_rows, subsample_batch,
                                               take_rows, yaw_starts)
from scan2cad_jrd.structures import CandidateFit, ObjectResult

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class FittingConfig:
    """How objects are fitted.

    k : sources retrieved per object (the best is deformed, the others recorded as runners-up);
    n_points : points per object fed to the model (and fitted by refine; seeded resample);
    seed : resampling seed; use_category_hints : retrieve only among the sources of an object's
        category hint, when the database has that category;
    yaw : the yaw search of :meth:`Fitter.pose` (None: :meth:`Fitter.fit_many` keeps the given frame);
    refine : the direct optimisation of :meth:`Fitter.refine` (None, the default: the network's
        output; use ``one_sided=True`` for partial scans);
    test_time_fit : the test-time fit of :meth:`Fitter.test_time_fit` (pose and part boxes of the
        top candidates against the scan, free space and support; None: not run);
    confidence : the confidence model of :meth:`Fitter.assess` (None: results stay "unchecked");
    category_diverse : the k candidates are the nearest ``k - (number of other categories taken)``
        sources plus the nearest source of each next-nearest other category (from a shortlist of
        ``shortlist_factor * k``), so the test-time fit and the size prior can choose between
        categories: retrieval is scale-free, and a partial scan of a cabinet front sat nearer five
        waste bins than any cabinet.
    approximate_above : databases of at least this many sources retrieve through an approximate
        index (:class:`~scan2cad_jrd.models.faiss_index.FaissIndex`, built once per Fitter, its
        shortlist re-ranked exactly) when faiss is installed (the ``faiss`` extra; without it the
        search stays exact, with a warning); None: always exact;
    approximate : that index's settings (its shortlist must cover the ``k * shortlist_factor``
        sources a category-diverse retrieval takes).
    """

    k: int = 5
    n_points: int = 1024
    seed: int = 0
    use_category_hints: bool = True
    yaw: Optional[YawConfig] = field(default_factory=YawConfig)
    refine: Optional[DOConfig] = None
    test_time_fit: Optional[TestTimeFitConfig] = None
    confidence: Optional[ConfidenceConfig] = field(default_factory=ConfidenceConfig)
    category_diverse: bool = True
    shortlist_factor: int = 8
    approximate_above: Optional[int] = 100_000
    approximate: FaissConfig = FaissConfig(nprobe=16, shortlist=256)

    def __post_init__(self) -> None:
        if self.shortlist_factor < 1:
            raise ValueError(f"shortlist_factor must be >= 1, got {self.shortlist_factor}")
        if self.k < 1 or self.n_points < 16:
            raise ValueError(f"k must be >= 1 and n_points >= 16, got {self.k}, {self.n_points}")
        if self.approximate_above is not None and self.approximate_above < 1:
            raise ValueError(f"approximate_above must be >= 1 or None, got {self.approximate_above}")


# ----------------------------------------------------------------------------------- batched helpers


def resample_points(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) float32: a seeded subset of ``points`` (K, 3) without repeats when K >= n, else all of
    them plus repeats drawn at random."""
    k = len(points)
    if k >= n:
        idx = np.sort(rng.choice(k, n, replace=False))
    else:
        idx = np.concatenate([np.arange(k), rng.choice(k, n - k, replace=True)])
    return np.ascontiguousarray(points[idx], dtype=np.float32)


def object_targets(canonical: Sequence[np.ndarray], instances: Sequence[int], n: int, seed: int) -> np.ndarray:
    """(T, n, 3) float32 model inputs: each object's canonical points (K_t, 3) resampled to ``n``
    with its own stream ``(seed, instance)`` (so an object's input does not depend on the others)."""
    return np.stack([resample_points(np.asarray(c, np.float64), n, np.random.default_rng([seed, int(i) & 0x7FFFFFFF]))
                     for c, i in zip(canonical, instances)])


class Fit(NamedTuple):
    """Retrieval + deformation of T targets.

    ids : (T, k) int64 model source indices, best first (-1: padding, see :func:`retrieve_top`);
    distance2 : (T, k) float32 their squared egocentric distances; params, raw : (T, P, 6) float32 of
    the top-1 (padded parts past each source's own); deformed : (T, S, 3) float32 deformed top-1
    samples; scan_to_deformed : (T,) float64 one-sided chamfer target → deformed.
    """

    ids: np.ndarray
    distance2: np.ndarray
    params: np.ndarray
    raw: np.ndarray
    deformed: np.ndarray
    scan_to_deformed: np.ndarray


def allowed_sources(prep: PreparedSources, hints: Sequence[Optional[str]]) -> Optional[np.ndarray]:
    """(T, N) bool: for a target with a category hint, the sources of that category (all when the
    hint names no source's category); None when no target has a usable hint."""
    cats = np.array(prep.categories)
    rows, any_hint = [], False
    for h in hints:
        mask = cats == h if h else np.zeros(len(cats), bool)
        if mask.any():
            any_hint = True
        else:
            mask = np.ones(len(cats), bool)
        rows.append(mask)
    return np.stack(rows) if any_hint else None


def retrieve_top(loaded: LoadedModel, prep: PreparedSources, targets: np.ndarray, k: int,
                 allowed: Optional[np.ndarray] = None):
    """``(ids (T, k) int64, distance2 (T, k) float32)``: the ``k`` nearest sources of each target
    (targets (T, N, 3) canonical), nearest first, restricted to ``allowed`` (T, N_sources) bool
    when given; a row with fewer than ``k`` allowed sources is padded with id -1 (distance inf)."""
    n_src = len(prep.source_ids)
    mask = None if allowed is None else torch.from_numpy(np.ascontiguousarray(allowed, bool))
    r = retrieve(loaded.model, prep.index, torch.from_numpy(targets), k=min(k, n_src), allowed=mask)
    return r.ids.numpy(), r.distance2.numpy().astype(np.float32)


def diverse_candidates(ids: np.ndarray, d2: np.ndarray, categories: Sequence[str], k: int):
    """``(ids (T, k), d2 (T, k))`` from a nearest-first shortlist (T, S) (id -1: padding): half the
    slots (at least one) for the nearest sources whatever their category, the rest for the nearest
    source of each next-nearest category not yet taken, then the nearest remaining sources; nearest
    first within the result. Falls back to plain nearest-first where the shortlist has one category."""
    t_n, s = ids.shape
    out_ids = np.full((t_n, k), -1, np.int64)
    out_d2 = np.full((t_n, k), np.inf, np.float32)
    n_free = max(1, (k + 1) // 2)
    for t in range(t_n):  # T objects x a short list: no hot path
        valid = [j for j in range(s) if ids[t, j] >= 0]
        chosen = valid[:n_free]
        seen = {categories[int(ids[t, j])] for j in chosen}
        for j in valid[n_free:]:
            if len(chosen) >= k:
                break
            cat = categories[int(ids[t, j])]
            if cat not in seen:
                chosen.append(j)
                seen.add(cat)
        chosen += [j for j in valid if j not in chosen][:k - len(chosen)]
        chosen = sorted(chosen)[:k]
        out_ids[t, :len(chosen)] = ids[t, chosen]
        out_d2[t, :len(chosen)] = d2[t, chosen]
    return out_ids, out_d2


def fit_targets(loaded: LoadedModel, prep: PreparedSources, targets: np.ndarray, k: int,
                allowed: Optional[np.ndarray] = None, shortlist: int = 0) -> Fit:
    """Retrieve the top-``k`` sources of each target (T, N, 3) and deform the top-1 towards it
    (``shortlist`` > k: the k are :func:`diverse_candidates` of the nearest ``shortlist``)."""
    if shortlist > k:
        ids, d2 = diverse_candidates(*retrieve_top(loaded, prep, targets, shortlist, allowed), prep.categories, k)
    else:
        ids, d2 = retrieve_top(loaded, prep, targets, k, allowed)
    t = torch.from_numpy(targets)
    d = deform(loaded.model, prep.index, t, torch.from_numpy(ids[:, 0]))
    with torch.no_grad():
        fid = one_sided_chamfer(t, d.deformed).double().numpy()
    return Fit(ids, d2, d.params.numpy(), d.raw.numpy(), d.deformed.numpy(), fid)


def object_result(prep: PreparedSources, fit: Fit, t: int, world_from_object: np.ndarray, instance: int,
                  extra_fit: Optional[Dict[str, float]] = None, params: Optional[np.ndarray] = None) -> ObjectResult:
    """The :class:`ObjectResult` of target ``t`` of ``fit`` (``params`` (P, 6) overrides the network's)."""
    j = int(fit.ids[t, 0])
    p = fit.params[t] if params is None else params
    figures = {"retrieval_distance": float(fit.distance2[t, 0]),
               "chamfer_scan_to_deformed": float(fit.scan_to_deformed[t])}
    figures.update(extra_fit or {})
    return ObjectResult(source_id=prep.source_ids[j], category=prep.categories[j],
                        part_parameters=np.asarray(p[: int(prep.n_parts[j])], np.float64),
                        world_from_object=np.asarray(world_from_object, np.float64), fit=figures,
                        runners_up=[prep.source_ids[int(i)] for i in fit.ids[t, 1:] if i >= 0],
                        instance_id=int(instance))


class ModelFitScorer:
    """Yaw scorer (:class:`~scan2cad_jrd.frontend.yaw.YawScorer`): one-sided chamfer of each
    candidate (H, N, 3) to its retrieved and deformed top-1 (lower is better); ``allowed``
    (N_sources,) bool restricts the retrieval to a category, or (T, N_sources) per object for
    :meth:`score_many`."""

    def __init__(self, loaded: LoadedModel, prep: PreparedSources, allowed: Optional[np.ndarray] = None):
        self.loaded = loaded
        self.prep = prep
        self.allowed = allowed

    def score(self, candidates: np.ndarray) -> np.ndarray:
        return self.score_many(candidates, np.zeros(len(candidates), np.int64))

    def score_many(self, candidates: np.ndarray, owner: np.ndarray) -> np.ndarray:
        """(H,) scores of candidates (H, N, 3) of several objects (``owner`` (H,) int64: the object
        of each, the row of a 2-D ``allowed``), all retrieved and deformed as one batch."""
        c = np.ascontiguousarray(candidates, np.float32)
        if c.ndim != 3 or c.shape[2] != 3:
            raise ValueError(f"candidates must have shape (H, N, 3), got {c.shape}")
        allowed = None
        if self.allowed is not None:
            a = np.asarray(self.allowed, bool)
            allowed = a[np.asarray(owner, np.int64)] if a.ndim == 2 else np.broadcast_to(a, (len(c), len(a)))
        return fit_targets(self.loaded, self.prep, c, 1, allowed).scan_to_deformed


class ObjectScene(NamedTuple):
    """What the test-time fit and the assessment know of T objects, each in its result's frame.

    targets : (T, n, 3) float32 canonical model inputs (seeded resample); maps : their free-space
    depth maps (the scan's viewpoints, else the hint); support_z : (T,) float32 the support height
    in each frame (nan: none); metres : (T,) float64 metres per canonical unit (nan: unknown);
    hinted : (T,) bool the free space comes from the viewpoint hint.
    """

    targets: np.ndarray
    maps: object
    support_z: np.ndarray
    metres: np.ndarray
    hinted: np.ndarray


MAX_MAP_POINTS = 20000


def object_scene(objects: Sequence[FitObject], frames: Sequence[np.ndarray], n_points: int, seed: int,
                 config: TestTimeFitConfig) -> ObjectScene:
    """The :class:`ObjectScene` of ``objects`` in the canonical frames ``frames`` ((4, 4) each,
    object → scan frame, gravity-aligned similarities). The depth maps use at most
    ``MAX_MAP_POINTS`` points per object (a seeded subset)."""
    canon, map_points, views, labels, support, metres, hinted = [], [], [], [], [], [], []
    for o, w in zip(objects, frames):
        pts = o.canonical_points(w)
        canon.append(pts)
        keep = np.arange(len(pts))
        if len(pts) > MAX_MAP_POINTS:
            rng = np.random.default_rng([seed, int(o.instance) & 0x7FFFFFFF])
            keep = np.sort(rng.choice(len(pts), MAX_MAP_POINTS, replace=False))
        map_points.append(pts[keep])
        if o.viewpoints is not None:
            views.append(apply_transform(np.linalg.inv(w), o.viewpoints))
            labels.append(None if o.point_views is None else o.point_views[keep])
        else:
            views.append(hint_viewpoints((pts.min(0) + pts.max(0)) / 2, config))
            labels.append(None)
        hinted.append(o.viewpoints is None and len(views[-1]) > 0)
        z, m = np.nan, np.nan
        if o.gravity_from_world is not None:
            g = o.gravity_from_world @ w  # object → gravity frame: Z up, metres
            m = float(np.cbrt(abs(np.linalg.det(g[:3, :3]))))
            aligned = np.allclose(g[2, :2], 0.0, atol=1e-4 * max(m, 1e-12))
            if aligned and o.support_height is not None and g[2, 2] > 0:
                z = (float(o.support_height) - g[2, 3]) / g[2, 2]
        support.append(z)
        metres.append(m if o.metric else np.nan)
    maps = build_depth_maps(map_points, views, labels, config.free_space)
    targets = object_targets(canon, [o.instance for o in objects], n_points, seed)
    return ObjectScene(targets, maps, np.array(support, np.float32), np.array(metres, np.float64), np.array(hinted))


def shape_extents(params: np.ndarray) -> np.ndarray:
    """(3,) float64 the bounding-box size of part boxes ``params`` (P, 6)."""
    p = np.asarray(params, np.float64)
    return (p[:, :3] + p[:, 3:]).max(0) - (p[:, :3] - p[:, 3:]).min(0)


def with_approximate_index(prep: PreparedSources, config: FittingConfig) -> PreparedSources:
    """``prep`` itself, or (``config.approximate_above`` sources or more, faiss installed) a copy
    whose index retrieves through a :class:`~scan2cad_jrd.models.faiss_index.FaissIndex` of its
    sources (the arrays are shared, not copied)."""
    n = len(prep.source_ids)
    if config.approximate_above is None or n < config.approximate_above or prep.index.vectors is None:
        return prep
    idx = prep.index
    try:
        ann = FaissIndex(SourceEmbeddings(idx.centers, idx.search_scales, idx.vectors), config.approximate)
    except DependencyError as e:
        logger.warning("%d sources: exact retrieval, no approximate index (%s)", n, e)
        return prep
    return prep._replace(index=dataclasses.replace(idx, approximate=ann))


# --------------------------------------------------------------------------------------------- fitter


class Fitter:
    """Fits objects with one loaded model and one database (see the module docstring).

    model : the :class:`~scan2cad_jrd.models.loading.LoadedModel`; database : the source database
    (it must hold the model's sources: InputError naming the model file otherwise); config : how.
    """

    def __init__(self, model: LoadedModel, database: SourceDatabase, config: FittingConfig = FittingConfig()):
        if not isinstance(config, FittingConfig):
            raise InputError(f"config must be a FittingConfig, got {type(config).__name__}")
        jm = model.model
        if jm.target_kind != "points" or jm.deformation_module != "parts":
            raise InputError(f"fitting scans needs a point-cloud model with the part deformation module; this one "
                             f"takes {jm.target_kind} targets and deforms with {jm.deformation_module!r} (an image "
                             "model: `scan2cad fit-image`)", model.path)
        self.model = model
        self.database = database
        self.config = config
        self.sources = with_approximate_index(model.prepared(database), config)
        self._sizes: Dict[ConfidenceConfig, CategorySizes] = {}

    @classmethod
    def from_files(cls, model: Optional[PathLike] = None, database: Optional[SourceDatabase] = None,
                   config: FittingConfig = FittingConfig(), cache_dir: Optional[PathLike] = None) -> "Fitter":
        """A fitter of the model file ``model`` (None: the bundled one) and ``database`` (None: the
        database the model records, rebuilt or found; ``cache_dir`` for a rebuild)."""
        loaded = load_model(model)
        db = database if database is not None else loaded.recorded_database(cache_dir)
        return cls(loaded, db, config)

    # -- steps

    def _allowed(self, hints: Sequence[Optional[str]]) -> Optional[np.ndarray]:
        return allowed_sources(self.sources, hints) if self.config.use_category_hints else None

    def _targets(self, canonical: Sequence[np.ndarray], objects: Sequence[FitObject]) -> np.ndarray:
        return object_targets(canonical, [o.instance for o in objects], self.config.n_points, self.config.seed)

    def retrieve_deform(self, objects: Sequence[ObjectLike]) -> List[ObjectResult]:
        """Retrieve the top-k sources and deform the best for every object, in its given frame."""
        objs = as_fit_objects(objects)
        if not objs:
            return []
        targets = self._targets([o.canonical_points() for o in objs], objs)
        fit = fit_targets(self.model, self.sources, targets, self.config.k, self._allowed([o.category for o in objs]),
                          self._shortlist())
        return [object_result(self.sources, fit, t, o.world_from_object, o.instance) for t, o in enumerate(objs)]

    def estimate_yaws(self, objects: Sequence[FitObject], allowed: Optional[np.ndarray] = None) -> List[YawResult]:
        """Per object, the yaw (about its canonical Z) whose retrieved and deformed top-1 fits best;
        the hypotheses of all objects are retrieved and deformed as one batch (per point count,
        :func:`~scan2cad_jrd.frontend.yaw.estimate_yaws`). ``allowed`` : (T, N_sources) bool or None."""
        yaw_config = self.config.yaw if self.config.yaw is not None else YawConfig()
        # the canonical frame at yaw 0 is gravity-aligned (a similarity of the gravity frame), so
        # turning about its Z and renormalising equals turning in the gravity frame
        scorer = ModelFitScorer(self.model, self.sources, allowed)
        return estimate_yaws([o.canonical_points() for o in objects], scorer.score_many, yaw_config)

    def pose(self, objects: Sequence[ObjectLike]) -> List[ObjectResult]:
        """Choose each object's yaw by the fit of its retrieved and deformed source, then retrieve
        and deform in that pose (``config.yaw``; its defaults when None)."""
        objs = as_fit_objects(objects)
        if not objs:
            return []
        allowed = self._allowed([o.category for o in objs])
        yaws = self.estimate_yaws(objs, allowed)
        canon, frames = [], []
        for o, yr in zip(objs, yaws):
            c = canonicalize(o.points, np.linalg.inv(o.world_from_object), yr.yaw)
            canon.append(c.points_canonical)
            frames.append(c.world_from_canonical)
        fit = fit_targets(self.model, self.sources, self._targets(canon, objs), self.config.k, allowed, self._shortlist())
        results = []
        for t, (o, yr) in enumerate(zip(objs, yaws)):
            extra = {"yaw_deg": float(np.degrees(yr.yaw)), "yaw_ambiguous": float(yr.ambiguous),
                     "yaw_best_score": float(yr.scores[yr.best_index]), "yaw_hypotheses": float(len(yr.hypotheses))}
            results.append(object_result(self.sources, fit, t, frames[t], o.instance, extra))
        return results

    def refine(self, objects: Sequence[ObjectLike], results: Sequence[ObjectResult]) -> List[ObjectResult]:
        """Direct optimisation (``config.refine``; InputError when None) of each result's part boxes
        towards its object's points (taken in the result's frame), started from the network's
        output; a result keeps the network's boxes when DO does not lower the one-sided chamfer."""
        do = self.config.refine
        if do is None:
            raise InputError("refine needs config.refine (a DOConfig)")
        objs = as_fit_objects(objects)
        self._check_pairs(objs, results, "refine")
        if not objs:
            return []
        ids = torch.tensor([self.sources.by_id[r.source_id] for r in results], dtype=torch.int64)
        canon = [o.canonical_points(r.world_from_object) for o, r in zip(objs, results)]
        targets = torch.from_numpy(self._targets(canon, objs))
        net = deform(self.model.model, self.sources.index, targets, ids)
        batch = take_sources(self.sources.index.batch, ids, trim=False)
        res = direct_optimize(batch, targets, do, init_raw=net.raw * (self.model.alpha / do.alpha))
        with torch.no_grad():
            before = one_sided_chamfer(targets, net.deformed).double().numpy()
            after = one_sided_chamfer(targets, deform_samples(batch, res.params)).double().numpy()
        out = []
        for t, (o, r) in enumerate(zip(objs, results)):
            better = after[t] <= before[t]
            params = res.params[t].numpy() if better else net.params[t].numpy()
            n = int(self.sources.n_parts[int(ids[t])])
            fit = dict(r.fit)
            fit.update({"chamfer_scan_to_deformed_network": float(before[t]),
                        "chamfer_scan_to_deformed": float(after[t] if better else before[t]),
                        "refine_steps": float(res.steps_run[t])})
            out.append(dataclasses.replace(r, part_parameters=np.asarray(params[:n], np.float64), fit=fit,
                                           instance_id=o.instance))
        return out

    def _check_pairs(self, objs: Sequence[FitObject], results: Sequence[ObjectResult], step: str) -> None:
        if len(objs) != len(results):
            raise InputError(f"{step} got {len(objs)} objects and {len(results)} results")
        unknown = [r.source_id for r in results if r.source_id not in self.sources.by_id]
        unknown += [u for r in results for u in r.runners_up if u not in self.sources.by_id]
        if unknown:
            raise InputError(f"sources {unknown[:3]} are not sources of the model", self.model.path)

    def _category_sizes(self, conf: ConfidenceConfig) -> CategorySizes:
        """The database's per-category size statistics under ``conf``, computed once per Fitter (the
        test-time fit's size prior and the confidence both use them)."""
        if conf not in self._sizes:
            self._sizes[conf] = category_sizes(self.sources.categories, self.sources.extents, conf)
        return self._sizes[conf]

    def _shortlist(self) -> int:
        """Sources retrieved before :func:`diverse_candidates` picks k (0: plain top-k)."""
        return self.config.k * self.config.shortlist_factor if self.config.category_diverse and self.config.k > 1 else 0

    def _candidate_size_d2(self, params: np.ndarray, sources: np.ndarray, metres: np.ndarray) -> np.ndarray:
        """(B,) size_d2 of each fitted candidate (params (B, P, 6) canonical, its source row, metres per
        canonical unit) against its own category's sources; 0 where the scale is unknown (a scan of
        relative scale) or the category has no size statistics."""
        sizes = self._category_sizes(self.config.confidence or ConfidenceConfig())
        out = np.zeros(len(sources))
        if not sizes.categories:
            return out
        for b, (src, m) in enumerate(zip(sources, metres)):
            ci = sizes.index(self.sources.categories[int(src)])
            if ci is None or not np.isfinite(m):
                continue
            out[b] = size_d2(sizes, shape_extents(params[b, :int(self.sources.n_parts[int(src)])]) * m)[ci]
        return out

    def test_time_fit(self, objects: Sequence[ObjectLike], results: Sequence[ObjectResult]) -> List[ObjectResult]:
        """Fit the pose and part boxes of each result's candidates (its source and runners-up, at
        most ``config.test_time_fit.k``) to its object's scan, batched over objects, candidates and
        yaw starts (:mod:`scan2cad_jrd.models.test_time_fit`; InputError when
        ``config.test_time_fit`` is None), and keep the best-scoring candidate. Each candidate starts
        from every yaw of :func:`~scan2cad_jrd.models.test_time_fit.yaw_starts` (each a frame of its
        own: the object re-canonicalised at that turn, the network's deformation towards it); a
        pre-screen (:func:`~scan2cad_jrd.models.test_time_fit.prescreen`) keeps the best
        ``starts_kept`` starts per candidate for the full fit (by the score and the stretch of the
        network's deformation; not by the size prior, which on generated rooms preferred the
        quarter-turned starts whose deformation happened to have a plausible size) — plus the
        given frame's start when its pre-screen is within ``given_start_margin`` of the best — and
        the candidate keeps its best fitted start. Each result records every candidate's score (``candidates``, best first;
        ``runners_up`` in the same order) and the fit figures ``test_time_score``,
        ``test_time_steps``, ``test_time_start_deg`` (the chosen start's turn of the points),
        ``test_time_starts`` (starts tried), ``test_time_yaw_deg`` (the fit's own yaw change from
        its start), ``test_time_shift``, ``test_time_rank`` (the chosen candidate's retrieval rank,
        0 = top-1) and the new ``chamfer_scan_to_deformed``; its frame turns and moves with the
        start and the fitted pose."""
        cfg = self.config.test_time_fit
        if cfg is None:
            raise InputError("test_time_fit needs config.test_time_fit (a TestTimeFitConfig)")
        objs = as_fit_objects(objects)
        self._check_pairs(objs, results, "test_time_fit")
        if not objs:
            return []
        by_id = self.sources.by_id
        t_n, k = len(objs), cfg.k
        ids = np.full((t_n, k), -1, np.int64)
        for t, r in enumerate(results):
            cand = [by_id[r.source_id]] + [by_id[u] for u in r.runners_up if u != r.source_id]
            cand = list(dict.fromkeys(cand))[:k]
            ids[t, :len(cand)] = cand
        if cfg.category_candidates:
            ids = np.concatenate([ids, self._category_extras(objs, results, ids)], 1)
        k = ids.shape[1]
        # one entry (object, start) per yaw start, each in its own canonical frame
        frames, ent_obj, ent_start, ent_yaw = [], [], [], []
        for t, (o, r) in enumerate(zip(objs, results)):
            w = np.asarray(r.world_from_object, np.float64)
            starts = yaw_starts(o.canonical_points(w), cfg)
            for h, yaw in enumerate(starts):
                frames.append(w if h == 0 else canonicalize(o.points, np.linalg.inv(w), float(yaw)).world_from_canonical)
                ent_obj.append(t)
                ent_start.append(h)
                ent_yaw.append(float(yaw))
        ent_obj_a, ent_start_a = np.array(ent_obj, np.int64), np.array(ent_start, np.int64)
        n_starts = np.bincount(ent_obj_a, minlength=t_n)
        scene = object_scene([objs[t] for t in ent_obj], frames, self.config.n_points, self.config.seed, cfg)
        e_n = len(frames)
        owner = np.repeat(np.arange(e_n), k)  # pair → entry
        cand_j = np.tile(np.arange(k), e_n)
        obj_of = ent_obj_a[owner]
        group = obj_of * k + cand_j  # pair → (object, candidate)
        flat = np.where(ids >= 0, ids, ids[:, :1])[obj_of, cand_j]
        targets = torch.from_numpy(scene.targets[owner])
        net = deform(self.model.model, self.sources.index, scene.targets, torch.from_numpy(flat),
                     owner=torch.from_numpy(owner))
        full = take_sources(self.sources.index.batch, flat, trim=True)
        p = full.max_parts
        batch = subsample_batch(full, cfg.n_shape_samples, cfg.seed)
        problem = FitProblem(batch, targets, torch.from_numpy(owner), net.raw[:, :p] * self.model.alpha, scene.maps,
                             torch.from_numpy(scene.support_z))
        rows = torch.arange(len(flat))
        if e_n > t_n:
            prior = np.where(ids.reshape(-1)[group] >= 0, 0.0, np.inf)  # padding never kept
            rows, key = prescreen(problem, torch.from_numpy(ent_start_a[owner]), torch.from_numpy(group), cfg, prior)
            pair_start = ent_start_a[owner]
            if cfg.shared_start:  # every candidate from the object's best starts (over all its pairs)
                entries = owner[best_in_groups(key, obj_of, cfg.starts_kept)]
                entries = np.union1d(entries, owner[close_to_best(key, obj_of, pair_start, cfg.given_start_margin)])
                rows = torch.from_numpy(np.flatnonzero(np.isin(owner, entries) & np.isfinite(prior)).astype(np.int64))
            else:  # each candidate's best starts, and its given frame's when that is close
                close = close_to_best(key, group, pair_start, cfg.given_start_margin)
                rows = torch.from_numpy(np.union1d(rows.numpy(), np.flatnonzero(close & np.isfinite(prior))).astype(np.int64))
            if k > cfg.k:  # category candidates: the cfg.k best candidates (by their best start) go on
                rn0 = rows.numpy()
                best_start = best_in_groups(key[rn0], group[rn0], 1)
                chosen = rn0[best_start][best_in_groups(key[rn0][best_start], obj_of[rn0][best_start], cfg.k)]
                keep_groups = np.isin(group[rn0], group[chosen])
                rows = torch.from_numpy(rn0[keep_groups])
        out = fit_pairs(problem_rows(problem, rows), cfg)
        rn = rows.numpy()
        valid = ids.reshape(-1)[group[rn]] >= 0
        score_r = np.where(valid, out.score.numpy(), np.inf)
        figs = evaluate_shapes(take_rows(full, rows), out.params, targets.index_select(0, rows),
                               problem.owner.index_select(0, rows), scene.maps, problem.support_z, cfg,
                               yaw=out.yaw, shift=out.shift)
        size_r = self._candidate_size_d2(out.params.double().numpy(), flat[rn], scene.metres[owner[rn]])
        key_r = np.log(np.maximum(score_r, 1e-30)) + cfg.size_prior_weight * size_r / 2.0
        # each candidate's best fitted start (its row among the fitted ones)
        picked = best_in_groups(key_r, group[rn], 1)
        best_row = np.full(t_n * k, -1, np.int64)
        best_row[group[rn][picked]] = picked
        score = np.where(best_row >= 0, score_r[np.maximum(best_row, 0)], np.inf).reshape(t_n, k)
        rank_key = np.where(best_row >= 0, key_r[np.maximum(best_row, 0)], np.inf).reshape(t_n, k)
        size = np.where(best_row >= 0, size_r[np.maximum(best_row, 0)], 0.0).reshape(t_n, k)
        results_out = []
        for t, (o, r) in enumerate(zip(objs, results)):
            order = [int(j) for j in np.argsort(rank_key[t], kind="stable") if np.isfinite(score[t, j])]
            best = int(best_row[t * k + order[0]])
            src = int(flat[rn[best]])
            entry = int(owner[rn[best]])
            motion = yaw_transform(float(out.yaw[best]), out.shift[best].double().numpy())
            cands = []
            for j in order:
                i = int(best_row[t * k + j])
                cands.append(CandidateFit(self.sources.source_ids[int(ids[t, j])], self.sources.categories[int(ids[t, j])],
                                          float(score[t, j]),
                                          {"chamfer_scan_to_deformed": float(figs["chamfer"][i]),
                                           "free_space": float(figs["free_space"][i]),
                                           "violating_share": float(figs["violating_share"][i]),
                                           "coverage@0.02": float(figs["coverage@0.02"][i]),
                                           "size_d2": float(size[t, j]),
                                           "retrieval_rank": float(j),
                                           "start_deg": float(np.degrees(ent_yaw[int(owner[rn[i]])]))}))
            fit = dict(r.fit)
            fit.update({"chamfer_scan_to_deformed": float(figs["chamfer"][best]),
                        "test_time_score": float(score[t, order[0]]), "test_time_steps": float(out.steps[best]),
                        "test_time_start_deg": float(np.degrees(ent_yaw[entry])),
                        "test_time_starts": float(n_starts[t]),
                        "test_time_yaw_deg": float(np.degrees(float(out.yaw[best]))),
                        "test_time_shift": float(out.shift[best].norm()), "test_time_rank": float(order[0]),
                        "test_time_hinted_views": float(scene.hinted[entry])})
            results_out.append(ObjectResult(
                source_id=self.sources.source_ids[src], category=self.sources.categories[src],
                part_parameters=out.params[best, :int(self.sources.n_parts[src])].double().numpy(),
                world_from_object=frames[entry] @ motion, fit=fit,
                runners_up=[c.source_id for c in cands[1:]], instance_id=o.instance, candidates=cands))
        return results_out

    def _category_extras(self, objs: Sequence[FitObject], results: Sequence[ObjectResult],
                         ids: np.ndarray) -> np.ndarray:
        """(T, C) int64 per object, the nearest source (in its result's frame) of each of the
        database's C categories that none of its candidates ``ids`` (T, k) has (-1: it has one, or
        the object's retrieval is restricted by a category hint)."""
        cats = sorted(set(self.sources.categories))
        cat_arr = np.array(self.sources.categories)
        t_n, c_n = len(objs), len(cats)
        canon = [o.canonical_points(r.world_from_object) for o, r in zip(objs, results)]
        targets = self._targets(canon, objs)
        per_cat = np.stack([cat_arr == c for c in cats])  # (C, N_sources)
        got, _ = retrieve_top(self.model, self.sources, np.repeat(targets, c_n, axis=0), 1, np.tile(per_cat, (t_n, 1)))
        extra = got[:, 0].reshape(t_n, c_n).copy()
        present = np.array([[c in {cat_arr[j] for j in row if j >= 0} for c in cats] for row in ids])
        extra[present] = -1
        hinted = self._allowed([o.category for o in objs])
        if hinted is not None:
            extra[~hinted.all(1)] = -1
        return extra

    def assess(self, objects: Sequence[ObjectLike], results: Sequence[ObjectResult]) -> List[ObjectResult]:
        """Each result with its confidence and match (``config.confidence``; InputError when None):
        the features of :mod:`scan2cad_jrd.models.confidence` measured on the result's shape against
        its object (the free space from the object's viewpoints, else the hint of
        ``config.test_time_fit`` or its defaults) are added to ``fit`` (``coverage@0.02``,
        ``coverage@0.05``, ``violating_share``, ``size_d2``, ``size_d2_best`` — the smallest over all
        categories, for the scan-level size warning — and ``log_chamfer``); a "no good match" result
        reports category "unknown" (the source's category moves to ``source_category``)."""
        conf_cfg = self.config.confidence
        if conf_cfg is None:
            raise InputError("assess needs config.confidence (a ConfidenceConfig)")
        objs = as_fit_objects(objects)
        self._check_pairs(objs, results, "assess")
        if not objs:
            return []
        cfg = self.config.test_time_fit or TestTimeFitConfig()
        ids = np.array([self.sources.by_id[r.source_id] for r in results], np.int64)
        batch = take_sources(self.sources.index.batch, ids, trim=True)
        params = batch.default_params.clone()
        for t, r in enumerate(results):
            params[t, :len(r.part_parameters)] = torch.from_numpy(r.part_parameters.astype(np.float32))
        scene = object_scene(objs, [r.world_from_object for r in results], self.config.n_points, self.config.seed, cfg)
        owner = torch.arange(len(objs))
        figs = evaluate_shapes(batch, params, torch.from_numpy(scene.targets), owner, scene.maps,
                               torch.from_numpy(scene.support_z), cfg, conf_cfg.coverage_thresholds)
        sizes = self._category_sizes(conf_cfg)
        out = []
        for t, (o, r) in enumerate(zip(objs, results)):
            cat = self.sources.categories[int(ids[t])]
            d2_all = size_d2(sizes, shape_extents(r.part_parameters) * scene.metres[t]) \
                if np.isfinite(scene.metres[t]) and sizes.categories else np.zeros(0)
            ci = sizes.index(cat)
            features = {"coverage@0.02": float(figs[f"coverage@{conf_cfg.coverage_thresholds[0]:g}"][t]),
                        "coverage@0.05": float(figs[f"coverage@{conf_cfg.coverage_thresholds[1]:g}"][t]),
                        "violating_share": float(figs["violating_share"][t]),
                        "size_d2": float(d2_all[ci]) if len(d2_all) and ci is not None else 0.0,
                        "log_chamfer": float(np.log10(max(figs["chamfer"][t], 1e-12)))}
            c = confidence(features, conf_cfg)
            match = verdict(c, conf_cfg)
            fit = dict(r.fit)
            fit.update(features)
            if len(d2_all):
                fit["size_d2_best"] = float(d2_all.min())
            out.append(dataclasses.replace(
                r, fit=fit, confidence=c, match=match, category=cat if match == "ok" else "unknown",
                source_category=None if match == "ok" else cat))
        return out

    # -- the chain

    def fit_many(self, objects: Sequence[ObjectLike]) -> List[ObjectResult]:
        """Fit every object: pose (retrieve_deform when ``config.yaw`` is None), then the test-time
        fit when ``config.test_time_fit`` is set, refine when ``config.refine`` is set, and the
        assessment when ``config.confidence`` is set."""
        objs = as_fit_objects(objects)
        results = self.pose(objs) if self.config.yaw is not None else self.retrieve_deform(objs)
        if self.config.test_time_fit is not None:
            results = self.test_time_fit(objs, results)
        if self.config.refine is not None:
            results = self.refine(objs, results)
        if self.config.confidence is not None:
            results = self.assess(objs, results)
        return results

    def fit(self, obj: ObjectLike) -> ObjectResult:
        """Fit one object (a :class:`FitObject`, or (K, 3) scan-frame points with Z up)."""
        return self.fit_many([obj])[0]


__all__ = ["FitObject", "as_fit_objects", "FittingConfig", "ObjectScene", "object_scene", "shape_extents", "resample_points", "object_targets", "Fit",
           "allowed_sources", "retrieve_top", "fit_targets", "with_approximate_index", "object_result", "ModelFitScorer", "Fitter"]
