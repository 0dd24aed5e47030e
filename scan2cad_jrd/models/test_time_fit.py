"""Test-time fitting of retrieved candidates against the scan (batched over objects × candidates).

For every pair (an object's scan points in its canonical frame, one of its top-k retrieved
sources started from the deformation network's output) one Adam optimisation, all pairs at once,
moves jointly

* the **pose**: yaw ``ψ`` about +Z (within ``±max_yaw_deg``), a shift ``τ`` (within ``±max_shift``
  per axis) and one scale per axis ``s`` (within ``exp(±max_log_scale)``): a shape sample ``y``
  goes to ``R_z(ψ) (s ⊙ y) + τ``;
* the **part boxes**, through each source's contact-preserving projection
  (:func:`~scan2cad_jrd.geometry.deform.params_from_raw`, ``alpha = 1``, started from the
  network's raw output);

on the objective (all distances in canonical units: the scanned object's bounding-box diagonal is 1)

* **scan → shape**, robust: mean over scan points of ``δ² log(1 + d² / δ²)``, ``d`` the distance to
  the nearest shape sample, ``δ = robust_scale`` (a Cauchy loss: outliers and points of other
  objects pull little);
* **free space** (weight ``free_space_weight``): mean over shape samples of the squared distance
  by which a sample lies in front of the observed surface as seen from the sensor
  (:mod:`scan2cad_jrd.geometry.free_space`; the viewpoints are the scan's cameras when known —
  synthetic scans carry them; for a room scan the pipeline passes :func:`scene_viewpoint`, a
  point above the room's centre — else, when ``viewpoint_hint`` asks for it, the hint "open above
  and in front": one viewpoint above the object's front, see :func:`hint_viewpoints`);
* **support contact** (weight ``support_weight``): the squared gap between the shape's bottom (the
  mean height of its ``support_samples`` lowest samples) and the support plane — the floor at
  z = 0 of the gravity frame, or never higher than the lowest scan point. It applies only when the
  scan's lowest point is within ``support_gap`` of the support (else the scan shows the object
  does not stand there);
* **symmetry** (weight ``symmetry_weight``) of the deformed source about its plane, for symmetric
  sources (mean squared distance between each sample's mirror image and its fixed mirror partner,
  :func:`symmetry_partners`); a small pull (``prior_weight``) towards the network's part boxes.

The scan → shape nearest neighbours are searched every ``match_every`` steps and kept in between
(the distances and gradients of the matched pairs are recomputed every step), and the optimisation
sees a fixed subset of ``n_fit_points`` scan points and ``n_shape_samples`` source samples per pair
(the final figures use all of the pair's targets). Every pair stops on its own when its objective has not improved by a relative ``tolerance`` for
``patience`` steps (the loop ends when all have stopped, at the latest after ``steps``); each
keeps its best iterate. The **score** of a pair is the fitted objective without the regularisers
(scan → shape + free space + support); an object's candidates are ranked by it.

The per-axis scale is folded into the part boxes at the end (an axis scale of an axis-aligned box
is exact), so the result is part parameters plus a rigid motion ``(ψ, τ)`` of the object frame.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Dict, NamedTuple, Optional, Sequence

import numpy as np
import torch

from scan2cad_jrd.geometry.chamfer import nearest_neighbors
from scan2cad_jrd.geometry.deform import deform_samples, params_from_raw
from scan2cad_jrd.geometry.footprint import footprint_angle
from scan2cad_jrd.geometry.free_space import DepthMapConfig, DepthMaps, free_space_violation
from scan2cad_jrd.geometry.symmetry import reflect_points
from scan2cad_jrd.structures.source_batch import SourceBatch

logger = logging.getLogger(__name__)


VIEWPOINT_HINTS = ("front_above", "none")


@dataclass(frozen=True)
class TestTimeFitConfig:
    """Settings of the test-time fit (see the module docstring).

    k : candidates fitted per object (the top-k retrieved); steps : most Adam steps; lr_shape : Adam
    rate of the part boxes (canonical units); lr_pose : Adam rate of the bounded pose variables;
    tolerance, patience : early stop per pair; match_every : steps between nearest-neighbour
    searches; n_fit_points : scan points per pair during the optimisation; robust_scale : δ of the
    Cauchy scan → shape loss; max_yaw_deg, max_shift, max_log_scale : pose bounds; free_space : the
    depth maps (bin size, margin); free_space_weight, support_weight, symmetry_weight,
    prior_weight : term weights; support_gap : the support term applies when the scan's lowest
    point is at most this far above the support; support_samples : lowest samples averaged as the
    shape's bottom; n_shape_samples : source samples per shape during the optimisation (a fixed
    seeded subset); viewpoint_hint : what an object without viewpoints gets: "none" (the default:
    no free-space term) or "front_above" (one viewpoint ``hint_distance`` object diagonals from its
    centre, in front of it and ``hint_elevation_deg`` above — on generated rooms this guess of
    where the sensor was made the fits worse than no free-space term, because the canonical front
    is often not the side the sensor saw); size_prior_weight : how much a candidate's size for its
    category counts when the candidates are ranked (metric scans only): the rank key is
    ``log(score) + size_prior_weight * size_d2 / 2`` (``size_d2``: mean squared z-score of the fitted
    shape's size against its category's sources, :func:`~scan2cad_jrd.models.confidence.size_d2`), a
    Gaussian size likelihood beside the fit — without it a bin stretched to a cabinet's size beat the
    cabinets it fits almost as well; seed : the subsets.

    Several yaw starts per candidate (:func:`yaw_starts`, :func:`prescreen`; the fit itself moves
    the yaw only within ``±max_yaw_deg`` of its start): quarter_turns : start also from the given
    frame's quarter turns (+90°, +180°, +270°); footprint_starts : start also from the orientation of
    the footprint's minimum-area rectangle (:func:`~scan2cad_jrd.geometry.footprint.footprint_angle`
    of the scan's XY points: the least-area rectangle, near-ties by the points on its sides) and its quarter turns, unless it lies within ``start_merge_deg`` of a
    start already taken; starts_kept : starts per candidate that go on to the full fit after a
    pre-screen of every (candidate, start) pair (the network-deformed source in the start's frame,
    no optimisation, scored by the fit's score on ``n_fit_points`` scan points); start_margin : the
    given frame's start is kept over another start unless the other's pre-screen score is lower by
    more than this share (a tie between a box's front and back goes to the pose stage's choice).
    With ``quarter_turns`` and ``footprint_starts`` off there is one start: the given frame.
    given_start_margin : the given frame's start also goes on to the full fit (beside the kept
    starts) whenever its best pre-screen key is within this much (log units, after
    ``start_margin``) of the best key (:func:`close_to_best`), and the full fit chooses: the
    pre-screen of the network's unfitted shape cannot tell near-ties apart (on generated rooms a
    stool whose pose-stage frame fitted best was moved a quarter turn on a pre-screen lead of 0.026
    after ``start_margin``, and its best candidate fitted twice as badly from there; 0.1 and 0.25
    gave the same results, inf — always — let quarter-turned tables keep the pose stage's wrong
    frame); 0: only when it is the best.
    start_stretch_weight : the pre-screen key also counts ``start_stretch_weight *``
    :func:`stretch` of the start's network-deformed shape (how far its bounding box's proportions
    moved from the source's own): the deformation can stretch a source turned a quarter off until
    it covers the scan as well (a 2:1 table turned 90° becomes a 1:2 table), and the start that
    needs the source least stretched is the one whose axes agree with the source's.
    shared_start : all of an object's candidates go on from the same ``starts_kept`` starts, those
    of its best pre-screened (candidate, start) pairs, instead of each candidate from its own best:
    then the size prior of the rank key chooses between candidates in one orientation, not the
    orientation (on generated rooms it preferred a quarter-turned start whose deformation happened
    to have a more plausible size).
    category_candidates : besides the k candidates, the nearest source (retrieval distance, in the
    given frame) of each database category none of them has joins the pre-screen, and the full fit
    takes the ``k`` candidates with the best pre-screen keys (each at its best starts), so the fit
    and the size prior can choose a category the retrieval ranked low (an object whose retrieval
    was restricted by a category hint gets none).
    """

    __test__ = False  # not a pytest test class, whatever its name

    k: int = 5
    steps: int = 40
    lr_shape: float = 5e-3
    lr_pose: float = 0.05
    tolerance: float = 1e-3
    patience: int = 6
    match_every: int = 4
    n_fit_points: int = 512
    robust_scale: float = 0.05
    max_yaw_deg: float = 20.0
    max_shift: float = 0.05
    max_log_scale: float = 0.2
    free_space: DepthMapConfig = field(default_factory=DepthMapConfig)
    free_space_weight: float = 1.0
    support_weight: float = 1.0
    support_gap: float = 0.5
    support_samples: int = 8
    symmetry_weight: float = 1.0
    prior_weight: float = 0.1
    n_shape_samples: int = 512
    viewpoint_hint: str = "none"
    hint_elevation_deg: float = 35.0
    hint_distance: float = 2.5
    size_prior_weight: float = 0.5
    quarter_turns: bool = True
    footprint_starts: bool = True
    start_merge_deg: float = 5.0
    starts_kept: int = 1
    start_margin: float = 0.05
    given_start_margin: float = 0.1
    start_stretch_weight: float = 1.0
    shared_start: bool = True
    category_candidates: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.k < 1 or self.steps < 0 or self.patience < 1 or self.support_samples < 1 or self.match_every < 1:
            raise ValueError("need k >= 1, steps >= 0, patience >= 1, support_samples >= 1, match_every >= 1")
        if self.n_shape_samples < 16 or self.n_fit_points < 16:
            raise ValueError("need n_shape_samples >= 16 and n_fit_points >= 16")
        positive = (self.lr_shape, self.lr_pose, self.robust_scale, self.hint_distance)
        if not all(v > 0 for v in positive):
            raise ValueError("lr_shape, lr_pose, robust_scale and hint_distance must be > 0")
        weights = (self.free_space_weight, self.support_weight, self.symmetry_weight, self.prior_weight, self.size_prior_weight,
                   self.tolerance, self.max_yaw_deg, self.max_shift, self.max_log_scale, self.support_gap)
        if not all(v >= 0 for v in weights):
            raise ValueError("weights, tolerance, pose bounds and support_gap must be >= 0")
        if self.starts_kept < 1 or not 0 <= self.start_merge_deg < 45 or self.start_margin < 0 \
                or self.start_stretch_weight < 0 or not self.given_start_margin >= 0:
            raise ValueError("need starts_kept >= 1, 0 <= start_merge_deg < 45, start_margin >= 0, "
                             "start_stretch_weight >= 0 and given_start_margin >= 0")
        if self.viewpoint_hint not in VIEWPOINT_HINTS:
            raise ValueError(f"viewpoint_hint must be one of {VIEWPOINT_HINTS}, got {self.viewpoint_hint!r}")
        if not -90 < self.hint_elevation_deg < 90:
            raise ValueError(f"hint_elevation_deg must lie in (-90, 90), got {self.hint_elevation_deg}")


class FitProblem(NamedTuple):
    """B pairs of T objects.

    batch : the B sources (padded parts); targets : (B, N, 3) float32 each pair's scan points,
    canonical; owner : (B,) int64 the object of each pair; init_raw : (B, P, 6) float32 start of the
    raw part change (``alpha = 1`` units, e.g. the network's raw output times its alpha);
    maps : the T objects' depth maps (None: no free-space term); support_z : (T,) float32 support
    height per object in its canonical frame (nan: no support term).
    """

    batch: SourceBatch
    targets: torch.Tensor
    owner: torch.Tensor
    init_raw: torch.Tensor
    maps: Optional[DepthMaps]
    support_z: torch.Tensor


class FitOutcome(NamedTuple):
    """Per pair: params (B, P, 6) float32 part boxes with the axis scale folded in; raw (B, P, 6)
    the raw change of the best iterate; yaw (B,) radians; shift (B, 3); scale (B, 3); score (B,)
    float64; terms : name → (B,) float64 (``data``, ``chamfer``, ``free_space``, ``support``,
    ``symmetry``, ``violating_share``: share of shape samples in the seen free space), measured on
    all the targets; steps (B,) int64."""

    params: torch.Tensor
    raw: torch.Tensor
    yaw: torch.Tensor
    shift: torch.Tensor
    scale: torch.Tensor
    score: torch.Tensor
    terms: Dict[str, torch.Tensor]
    steps: torch.Tensor


def rotation_z_torch(yaw: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations about +Z of ``yaw`` (B,) radians (differentiable)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


def _subset(n: int, k: int, seed: int) -> torch.Tensor:
    """(min(n, k),) int64 sorted seeded subset of range(n)."""
    if n <= k:
        return torch.arange(n)
    return torch.from_numpy(np.sort(np.random.default_rng(seed).choice(n, k, replace=False)))


def subsample_batch(batch: SourceBatch, n: int, seed: int) -> SourceBatch:
    """``batch`` with a fixed seeded subset of ``n`` of its samples (all when it has no more)."""
    s = batch.samples.shape[1]
    if s <= n:
        return batch
    idx = _subset(s, n, seed)
    fields = dict(batch.__dict__)
    for k in ("samples", "samples_local", "sample_part"):
        fields[k] = fields[k].index_select(1, idx).contiguous()
    return SourceBatch(**fields)


def hint_viewpoints(center: np.ndarray, config: TestTimeFitConfig) -> np.ndarray:
    """(V, 3) float64 the viewpoint hint in an object's canonical frame (front −Y, Z up, unit
    diagonal): for "front_above", ``hint_distance`` from ``center`` (3,), in front of the object and
    ``hint_elevation_deg`` above it; none (V = 0) for "none"."""
    if config.viewpoint_hint == "none":
        return np.zeros((0, 3))
    el = math.radians(config.hint_elevation_deg)
    d = np.array([0.0, -math.cos(el), math.sin(el)]) * config.hint_distance
    return (np.asarray(center, np.float64) + d)[None]


def scene_viewpoint(scene_points: np.ndarray, object_points: np.ndarray, height: float = 1.5,
                    min_scene_ratio: float = 3.0) -> Optional[np.ndarray]:
    """(1, 3) float64 a viewpoint hint for an object of a room scan, gravity frame (Z up, metres,
    floor at 0): above the centre of the scan's bounding box at ``height`` — a room is scanned
    from inside, so the sensor saw each object from the room's side. None unless the scan is a
    room around the object: its footprint at least ``min_scene_ratio`` times the object's
    (diagonals) and its centre outside the object's footprint (a single-object scan tells nothing
    about where the sensor was, and a wrong guess pushes the fit the wrong way). scene_points
    (M, 3), object_points (K, 3)."""
    lo, hi = np.min(scene_points, 0), np.max(scene_points, 0)
    c = (lo + hi) / 2
    olo, ohi = np.min(object_points, 0), np.max(object_points, 0)
    size = float(np.linalg.norm(ohi[:2] - olo[:2]))
    if float(np.linalg.norm(hi[:2] - lo[:2])) < min_scene_ratio * size:
        return None
    if float(np.linalg.norm(c[:2] - (olo[:2] + ohi[:2]) / 2)) <= 0.5 * size:
        return None
    return np.array([[c[0], c[1], float(height)]])


class _Pose(NamedTuple):
    yaw: torch.Tensor
    shift: torch.Tensor
    scale: torch.Tensor


def _pose(a: torch.Tensor, config: TestTimeFitConfig) -> _Pose:
    """Bounded pose of the unconstrained variables ``a`` (B, 7): yaw, shift (3), log-scale (3)."""
    t = torch.tanh(a)
    return _Pose(t[:, 0] * math.radians(config.max_yaw_deg), t[:, 1:4] * config.max_shift,
                 torch.exp(t[:, 4:7] * config.max_log_scale))


def _placed(local: torch.Tensor, pose: _Pose) -> torch.Tensor:
    """(B, S, 3) ``R_z(ψ) (s ⊙ y) + τ`` of deformed samples ``local`` (B, S, 3)."""
    rot = rotation_z_torch(pose.yaw)
    return torch.einsum("bij,bsj->bsi", rot, local * pose.scale[:, None]) + pose.shift[:, None]


def symmetry_partners(batch: SourceBatch) -> torch.Tensor:
    """(B, S) int64: for each default sample of a symmetric source, its nearest sample after
    reflection across the source's plane (its own index for sources without one). Deformations
    that keep the symmetry keep these pairs mirror images, so the symmetry term is a sum over fixed
    pairs (no nearest-neighbour search per step)."""
    b, s = batch.samples.shape[:2]
    own = torch.arange(s).expand(b, s).clone()
    rows = torch.nonzero(batch.has_symmetry).squeeze(1)
    if len(rows):
        x = batch.samples.index_select(0, rows)
        own[rows] = nearest_neighbors(reflect_points(x, batch.symmetry_plane.index_select(0, rows)), x).idx
    return own


def shape_terms(batch: SourceBatch, params: torch.Tensor, targets: torch.Tensor, owner: torch.Tensor,
                maps: Optional[DepthMaps], support_z: torch.Tensor, config: TestTimeFitConfig,
                pose: Optional[_Pose] = None, matches: Optional[torch.Tensor] = None,
                partners: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """The objective's terms, each (B,), of shapes ``params`` (B, P, 6) of ``batch`` placed by
    ``pose`` (None: as they are) against ``targets`` (B, N, 3) of objects ``owner`` (B,); also
    ``chamfer`` (mean squared scan → shape distance), ``violating_share``, the squared distances
    ``d2`` (B, N) of the scan points to their matched samples and the matches ``idx`` (B, N).

    matches : (B, N) int64 the shape sample matched to each scan point (None: the nearest, searched
    now); partners : (B, S) int64 mirror partners of :func:`symmetry_partners` (None: no symmetry term).
    """
    local = deform_samples(batch, params)
    shape = local if pose is None else _placed(local, pose)
    if matches is None:
        matches = nearest_neighbors(targets, shape).idx
    matched = torch.gather(shape, 1, matches[..., None].expand(-1, -1, 3))
    d2 = ((targets - matched) ** 2).sum(-1)
    delta2 = config.robust_scale ** 2
    out = {"data": (delta2 * torch.log1p(d2 / delta2)).mean(1), "chamfer": d2.mean(1).detach(), "d2": d2.detach(),
           "idx": matches}
    if maps is not None and config.free_space_weight > 0:
        viol = free_space_violation(shape, maps, owner)
        out["free_space"] = (viol ** 2).mean(1)
        out["violating_share"] = (viol > 0).to(viol.dtype).mean(1).detach()
    else:
        out["free_space"] = torch.zeros_like(out["data"])
        out["violating_share"] = torch.zeros_like(out["data"])
    sz = support_z.index_select(0, owner).to(shape.dtype)
    use = torch.isfinite(sz)
    if bool(use.any()) and config.support_weight > 0:
        k = min(config.support_samples, shape.shape[1])
        bottom = -torch.topk(-shape[..., 2], k, dim=1).values.mean(1)
        floor = torch.minimum(torch.where(use, sz, torch.zeros_like(sz)), targets[..., 2].amin(1))
        near = (targets[..., 2].amin(1) - floor) <= config.support_gap
        out["support"] = torch.where(use & near, (bottom - floor) ** 2, torch.zeros_like(bottom))
    else:
        out["support"] = torch.zeros_like(out["data"])
    if partners is not None and config.symmetry_weight > 0 and bool(batch.has_symmetry.any()):
        plane = torch.where(batch.has_symmetry[:, None], batch.symmetry_plane.to(local.dtype),
                            torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=local.dtype))  # any plane where unused
        mirrored = reflect_points(local, plane)
        partner = torch.gather(local, 1, partners[..., None].expand(-1, -1, 3))
        sym = ((mirrored - partner) ** 2).sum(-1).mean(1)
        out["symmetry"] = torch.where(batch.has_symmetry, sym, torch.zeros_like(sym))
    else:
        out["symmetry"] = torch.zeros_like(out["data"])
    return out


def take_rows(batch: SourceBatch, rows: torch.Tensor) -> SourceBatch:
    """The sources ``rows`` (R,) int64 of ``batch`` (padding kept)."""
    return SourceBatch(**{k: None if v is None else v.index_select(0, rows) for k, v in batch.__dict__.items()})


def _terms(problem: FitProblem, raw: torch.Tensor, a: torch.Tensor, config: TestTimeFitConfig,
           rows: torch.Tensor, matches: Optional[torch.Tensor] = None,
           partners: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """The objective's terms (each (R,)) for the pairs ``rows``."""
    batch = problem.batch if len(rows) == len(problem.batch) else take_rows(problem.batch, rows)
    out = shape_terms(batch, params_from_raw(batch, raw, 1.0), problem.targets.index_select(0, rows),
                      problem.owner.index_select(0, rows), problem.maps, problem.support_z, config, _pose(a, config),
                      matches, partners)
    out["prior"] = ((raw - problem.init_raw.index_select(0, rows)) ** 2).sum((1, 2))
    return out


def _score(t: Dict[str, torch.Tensor], config: TestTimeFitConfig) -> torch.Tensor:
    return t["data"] + config.free_space_weight * t["free_space"] + config.support_weight * t["support"]


def _objective(t: Dict[str, torch.Tensor], config: TestTimeFitConfig) -> torch.Tensor:
    return _score(t, config) + config.symmetry_weight * t["symmetry"] + config.prior_weight * t["prior"]


def evaluate_shapes(batch: SourceBatch, params: torch.Tensor, targets: torch.Tensor, owner: torch.Tensor,
                    maps: Optional[DepthMaps], support_z: torch.Tensor, config: TestTimeFitConfig,
                    thresholds: Sequence[float] = (0.02, 0.05), yaw: Optional[torch.Tensor] = None,
                    shift: Optional[torch.Tensor] = None) -> Dict[str, np.ndarray]:
    """The figures (each (B,) float64) of shapes ``params`` (B, P, 6), turned by ``yaw`` (B,) and
    moved by ``shift`` (B, 3) when given, against their objects' ``targets`` (B, N, 3): the terms
    of :func:`shape_terms` (no symmetry term), the ``score`` and ``coverage@t`` (share of scan
    points within ``t`` of a shape sample) for each of ``thresholds``."""
    pose = None
    if yaw is not None or shift is not None:
        b = params.shape[0]
        pose = _Pose(torch.zeros(b) if yaw is None else yaw, torch.zeros((b, 3)) if shift is None else shift,
                     torch.ones((b, 3)))
    with torch.no_grad():
        t = shape_terms(batch, params, targets, owner, maps, support_z, config, pose)
        out = {k: v.double().numpy() for k, v in t.items() if k not in ("d2", "idx")}
        out["score"] = _score(t, config).double().numpy()
        for th in thresholds:
            out[f"coverage@{th:g}"] = (t["d2"] <= th * th).double().mean(1).numpy()
    return out


class _Adam:
    """Adam (Kingma & Ba) on a few tensors with a learning rate each. ``torch.optim.Adam`` would do,
    but constructing the first torch optimiser of a process imports ``torch._dynamo`` (measured
    3-10 s on the shared 2-core machine), a cost every pipeline worker would pay for a 40-step fit."""

    def __init__(self, params, lrs, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params, self.lrs, self.betas, self.eps, self.t = list(params), list(lrs), betas, eps, 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        b1, b2 = self.betas
        for p, lr, m, v in zip(self.params, self.lrs, self.m, self.v):
            if p.grad is None:
                continue
            m.mul_(b1).add_(p.grad, alpha=1 - b1)
            v.mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
            denom = (v / (1 - b2 ** self.t)).sqrt_().add_(self.eps)
            p.addcdiv_(m, denom, value=-lr / (1 - b1 ** self.t))
            p.grad = None


def fit_pairs(problem: FitProblem, config: TestTimeFitConfig = TestTimeFitConfig()) -> FitOutcome:
    """Run the test-time fit of every pair of ``problem`` (see the module docstring). Gradients do
    not flow out of this function; the final terms are measured on all of each pair's targets."""
    b = len(problem.batch)
    if problem.targets.shape[0] != b or problem.init_raw.shape[0] != b or problem.owner.shape != (b,):
        raise ValueError(f"problem rows disagree: batch {b}, targets {tuple(problem.targets.shape)}, "
                         f"init_raw {tuple(problem.init_raw.shape)}, owner {tuple(problem.owner.shape)}")
    fit_targets = problem.targets.index_select(1, _subset(problem.targets.shape[1], config.n_fit_points, config.seed))
    fit_problem = problem._replace(targets=fit_targets)
    with torch.no_grad():
        partners = symmetry_partners(problem.batch) if config.symmetry_weight > 0 else None
    raw0 = problem.init_raw.detach().to(torch.float32)
    raw = raw0.clone().requires_grad_(True)
    a = torch.zeros((b, 7), dtype=torch.float32, requires_grad=True)
    opt = _Adam([raw, a], [config.lr_shape, config.lr_pose])
    best = torch.full((b,), float("inf"), dtype=torch.float32)
    best_raw, best_a = raw0.clone(), torch.zeros((b, 7))
    stale = torch.zeros(b, dtype=torch.int64)
    steps = torch.zeros(b, dtype=torch.int64)
    everyone = torch.arange(b)
    matches = torch.zeros(fit_targets.shape[:2], dtype=torch.int64)
    for it in range(config.steps):
        active = everyone[stale < config.patience]
        if len(active) == 0:
            break
        terms = _terms(fit_problem, raw.index_select(0, active), a.index_select(0, active), config, active,
                       None if it % config.match_every == 0 else matches.index_select(0, active),
                       None if partners is None else partners.index_select(0, active))
        matches[active] = terms["idx"]
        loss = _objective(terms, config)
        with torch.no_grad():
            cur, prev = loss.detach(), best[active]
            better = cur < prev
            improved = cur < prev * (1.0 - config.tolerance)
            best[active] = torch.where(better, cur, prev)
            best_raw[active] = torch.where(better[:, None, None], raw.detach()[active], best_raw[active])
            best_a[active] = torch.where(better[:, None], a.detach()[active], best_a[active])
            stale[active] = torch.where(improved, torch.zeros_like(stale[active]), stale[active] + 1)
            steps[active] += 1
        loss.sum().backward()
        opt.step()
    with torch.no_grad():
        terms = _terms(problem, best_raw, best_a, config, everyone, None, partners)
        pose = _pose(best_a, config)
        params = params_from_raw(problem.batch, best_raw, 1.0)
        s = pose.scale[:, None, :]
        folded = torch.cat([params[..., :3] * s, params[..., 3:] * s], -1)
        folded = torch.where(problem.batch.part_mask[..., None], folded, params)
    logger.debug("test-time fit: %d pairs, %d steps at most", b, int(steps.max()) if b else 0)
    keep = ("data", "chamfer", "free_space", "support", "symmetry", "violating_share")
    return FitOutcome(folded, best_raw, pose.yaw, pose.shift, pose.scale, _score(terms, config).double(),
                      {k: terms[k].double() for k in keep}, steps)


def yaw_starts(points: np.ndarray, config: TestTimeFitConfig) -> np.ndarray:
    """(H,) float64 the yaw starts (radians, the turn of the object's points about their XY box
    centre, as :func:`~scan2cad_jrd.frontend.objects.canonicalize` takes it) of an object whose
    points (K, 3) are in its given frame: 0 first, then (``quarter_turns``) π/2, π, 3π/2, then
    (``footprint_starts``) the turn that lays the footprint's minimum-area rectangle along the axes
    and its quarter turns, when it is more than ``start_merge_deg`` from every start already taken."""
    starts = [0.0] + ([math.pi / 2, math.pi, 3 * math.pi / 2] if config.quarter_turns else [])
    if config.footprint_starts:
        # turning the points by -angle lays the rectangle's first side along +X
        base = -footprint_angle(np.asarray(points, np.float64)[:, :2])
        merge = math.radians(config.start_merge_deg)
        for q in range(4):
            a = base + q * math.pi / 2
            gap = np.abs((np.asarray(starts) - a + math.pi) % (2 * math.pi) - math.pi)
            if gap.min() > merge:
                starts.append(a % (2 * math.pi))
    return np.asarray(starts, np.float64)


def _extents(batch: SourceBatch, params: torch.Tensor) -> torch.Tensor:
    """(B, 3) bounding-box size of the real parts of ``params`` (B, P, 6)."""
    m = batch.part_mask[..., None]
    lo = torch.where(m, params[..., :3] - params[..., 3:], torch.full_like(params[..., :3], float("inf"))).amin(1)
    hi = torch.where(m, params[..., :3] + params[..., 3:], torch.full_like(params[..., :3], -float("inf"))).amax(1)
    return hi - lo


def stretch(batch: SourceBatch, params: torch.Tensor, floor: float = 1e-3) -> torch.Tensor:
    """(B,) float64 the squared log change of the proportions of the shapes ``params`` (B, P, 6)
    from their sources' own (``batch.default_params``): ``Σ_axes (log(e_a / ē) − log(e⁰_a / ē⁰))²``
    with ``e`` the bounding-box size (each at least ``floor``) and ``ē`` its geometric mean (a
    uniform scale is no stretch)."""
    e = torch.log(_extents(batch, params).double().clamp_min(floor))
    e0 = torch.log(_extents(batch, batch.default_params).double().clamp_min(floor))
    d = (e - e.mean(1, keepdim=True)) - (e0 - e0.mean(1, keepdim=True))
    return (d ** 2).sum(1)


def best_in_groups(key: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """(R,) int64 sorted indices: the ``n`` lowest ``key`` (B,) of every ``group`` (B,) int64 (ties
    to the lower index; a non-finite key is never kept)."""
    key, group = np.asarray(key, np.float64), np.asarray(group, np.int64)
    b = len(key)
    if b == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((np.arange(b), key, group))
    g = group[order]
    first = np.r_[0, np.flatnonzero(np.diff(g)) + 1]
    pos = np.arange(b) - np.repeat(first, np.diff(np.r_[first, b]))
    keep = order[(pos < n) & np.isfinite(key[order])]
    return np.sort(keep).astype(np.int64)


def close_to_best(key: np.ndarray, group: np.ndarray, start_index: np.ndarray, margin: float) -> np.ndarray:
    """(B,) bool: the rows with ``start_index`` (B,) 0 (the given frame) of the groups (``group``
    (B,) int64) whose lowest given-frame ``key`` (B,) float64 is at most ``margin`` above the
    group's lowest key (a non-finite key is never close)."""
    key, group = np.asarray(key, np.float64), np.asarray(group, np.int64)
    given = np.asarray(start_index) == 0
    if len(key) == 0:
        return np.zeros(0, bool)
    _, g = np.unique(group, return_inverse=True)
    best = np.full(g.max() + 1, np.inf)
    np.minimum.at(best, g, np.where(np.isfinite(key), key, np.inf))
    best_given = np.full(g.max() + 1, np.inf)
    np.minimum.at(best_given, g, np.where(given & np.isfinite(key), key, np.inf))
    ok = np.isfinite(best_given) & (best_given <= best + margin)
    return given & np.isfinite(key) & ok[g]


def prescreen(problem: FitProblem, start_index: torch.Tensor, group: torch.Tensor, config: TestTimeFitConfig,
              prior: Optional[np.ndarray] = None):
    """``(rows (R,) int64 sorted, key (B,) float64)``: the rows of ``problem`` to fit fully — per
    ``group`` (B,) int64 (the pairs of one candidate at its several starts) the ``starts_kept`` best
    (:func:`best_in_groups`) — and every pair's pre-screen key ``log(score) + prior``: the score of
    the start's shape (``init_raw``, no pose change, no optimisation; ``n_fit_points`` scan points),
    ``prior`` (B,) float64 e.g. the size prior of the rank key (None: 0; inf: never kept), plus
    ``start_stretch_weight`` times the shape's :func:`stretch`, the row
    with ``start_index`` (B,) 0 (the given frame) counted better by ``start_margin`` (its score
    divided by ``1 + start_margin``)."""
    b = len(problem.batch)
    if start_index.shape != (b,) or group.shape != (b,):
        raise ValueError(f"start_index and group must have shape ({b},), got {tuple(start_index.shape)}, "
                         f"{tuple(group.shape)}")
    if b == 0:
        return torch.zeros(0, dtype=torch.int64), np.zeros(0)
    sub = problem.targets.index_select(1, _subset(problem.targets.shape[1], config.n_fit_points, config.seed))
    with torch.no_grad():
        params = params_from_raw(problem.batch, problem.init_raw, 1.0)
        t = shape_terms(problem.batch, params, sub, problem.owner, problem.maps, problem.support_z, config)
        key = np.log(np.maximum(_score(t, config).double().numpy(), 1e-30))
        if config.start_stretch_weight > 0:
            key = key + config.start_stretch_weight * stretch(problem.batch, params).numpy()
    if prior is not None:
        key = key + np.asarray(prior, np.float64)
    key = np.where(start_index.numpy() == 0, key - math.log1p(config.start_margin), key)
    return torch.from_numpy(best_in_groups(key, group.numpy(), config.starts_kept)), key


def problem_rows(problem: FitProblem, rows: torch.Tensor) -> FitProblem:
    """The sub-problem of pairs ``rows`` (R,) int64 (the objects, their maps and support stay)."""
    return problem._replace(batch=take_rows(problem.batch, rows), targets=problem.targets.index_select(0, rows),
                            owner=problem.owner.index_select(0, rows), init_raw=problem.init_raw.index_select(0, rows))


__all__ = ["VIEWPOINT_HINTS", "TestTimeFitConfig", "FitProblem", "FitOutcome", "rotation_z_torch", "subsample_batch",
           "hint_viewpoints", "scene_viewpoint",
           "symmetry_partners", "shape_terms", "evaluate_shapes", "fit_pairs", "take_rows", "yaw_starts", "best_in_groups", "close_to_best", "stretch", "prescreen",
           "problem_rows"]
