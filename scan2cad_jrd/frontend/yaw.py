"""Yaw of a scanned object: which way it faces (the canonical front is -Y).

Gravity fixes every rotation but the one about Z. :func:`estimate_yaw` turns the object about +Z
(around its bounding-box centre) to a set of hypotheses — a uniform circle plus the principal axes
of its footprint and their quarter turns — re-normalises each with the shared normalisation, and lets
a pluggable :class:`YawScorer` rate them (lower is better). The real scorer retrieves and deforms a
CAD model and returns the one-sided scan-to-model chamfer; :class:`TemplateChamferScorer` is the
simple reference used in tests.

Symmetric objects (a round table) score alike under many turns; to avoid flapping between them,
every hypothesis within the tie tolerance of the best counts as tied and the one with the smallest
``|yaw|`` wins, with ``ambiguous`` set.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.objects import yaw_about_center
from scan2cad_jrd.geometry.canonical import normalize_points
from scan2cad_jrd.geometry.resample import resample
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.structures._checks import as_array

logger = logging.getLogger(__name__)


@runtime_checkable
class YawScorer(Protocol):
    """Rates yaw hypotheses of one object."""

    def score(self, candidates: np.ndarray) -> np.ndarray:
        """candidates : (H, N, 3) float32 canonical points, one set per hypothesis -> (H,) float,
        lower is better."""
        ...


class TemplateChamferScorer:
    """Reference scorer: one-sided mean squared distance from each candidate to a template cloud.

    template : (M, 3) canonical points of the object in its canonical pose (front towards -Y).
    """

    def __init__(self, template: np.ndarray):
        t = as_array("template", template, np.float64, (None, 3))
        if len(t) == 0:
            raise ValueError("template must have at least one point, got shape (0, 3)")
        self._tree = cKDTree(t)

    def score(self, candidates: np.ndarray) -> np.ndarray:
        c = np.asarray(candidates, np.float64)
        if c.ndim != 3 or c.shape[2] != 3:
            raise ValueError(f"candidates must have shape (H, N, 3), got {c.shape}")
        d, _ = self._tree.query(c.reshape(-1, 3), k=1)
        return (d.reshape(c.shape[:2]) ** 2).mean(axis=1)


@dataclass(frozen=True)
class YawConfig:
    """Yaw search.

    n_hypotheses : uniform turns over the full circle (8-16).
    principal_axes : also try the turns that align the footprint's principal axes (PCA of XY) with
        X and Y, and their quarter turns.
    tie_rel_tol, tie_abs_tol : a hypothesis is tied with the best when its score is at most
        ``best * (1 + tie_rel_tol) + tie_abs_tol``.
    ambiguity_deg : ties farther than this from the chosen yaw make the result ambiguous.
    refine_steps : after the coarse search, this many extra hypotheses evenly spread over
        (-step/2, step/2) around the best (0: none).
    max_points : points scored per hypothesis (a seeded subsample of larger objects).
    seed : subsampling seed.
    """

    n_hypotheses: int = 12
    principal_axes: bool = True
    tie_rel_tol: float = 0.05
    tie_abs_tol: float = 1e-5
    ambiguity_deg: float = 15.0
    refine_steps: int = 0
    max_points: int = 2048
    seed: int = 0

    def __post_init__(self) -> None:
        if not 8 <= self.n_hypotheses <= 16:
            raise InputError(f"n_hypotheses must be in 8..16, got {self.n_hypotheses}")
        if self.tie_rel_tol < 0 or self.tie_abs_tol < 0 or self.refine_steps < 0 or self.max_points < 3:
            raise InputError("tie tolerances and refine_steps must be >= 0, max_points >= 3")


@dataclass(frozen=True)
class YawResult:
    """yaw : chosen turn in radians, in (-pi, pi]; scores : (H,) per hypothesis;
    hypotheses : (H,) float64 radians in (-pi, pi]; ambiguous : tied hypotheses far from the choice;
    best_index : position of ``yaw`` in ``hypotheses``."""

    yaw: float
    scores: np.ndarray
    hypotheses: np.ndarray
    ambiguous: bool
    best_index: int


def wrap_angle(a):
    """Angles (radians) wrapped to (-pi, pi]."""
    w = np.mod(np.asarray(a, np.float64) + np.pi, 2 * np.pi) - np.pi
    return np.where(w <= -np.pi + 1e-12, np.pi, w)


def principal_yaws(points: np.ndarray) -> np.ndarray:
    """(4,) turns (radians) that bring the XY principal axis of ``points`` (N, 3) onto X, and its
    quarter turns."""
    xy = points[:, :2] - points[:, :2].mean(0)
    if len(xy) < 2:
        return np.zeros(0)
    w, v = np.linalg.eigh(xy.T @ xy)
    major = v[:, np.argmax(w)]
    base = -np.arctan2(major[1], major[0])
    return wrap_angle(base + np.arange(4) * np.pi / 2)


def yaw_hypotheses(points: np.ndarray, config: YawConfig) -> np.ndarray:
    """(H,) float64 distinct hypotheses (radians, (-pi, pi]) for ``points`` (N, 3), gravity frame."""
    hyp = [wrap_angle(np.arange(config.n_hypotheses) * 2 * np.pi / config.n_hypotheses)]
    if config.principal_axes:
        hyp.append(principal_yaws(points))
    h = np.concatenate(hyp)
    # Drop near-duplicates (keep the first occurrence, uniform grid first).
    keep = []
    for i, a in enumerate(h):
        if all(abs(wrap_angle(a - h[j])) > 1e-6 for j in keep):
            keep.append(i)
    return h[keep]


def candidate_points(points: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(H, N, 3) float32: ``points`` (N, 3, gravity frame) turned by each yaw about the bounding-box
    centre and normalised with the shared normalisation."""
    out = np.empty((len(yaws), len(points), 3), np.float32)
    for i, a in enumerate(yaws):  # H <= ~30 hypotheses; each step is vectorised over the points
        out[i] = normalize_points(apply_transform(yaw_about_center(points, float(a)), points))[0]
    return out


def _choose(yaws: np.ndarray, scores: np.ndarray, config: YawConfig):
    best = float(np.min(scores))
    tied = np.flatnonzero(scores <= best * (1 + config.tie_rel_tol) + config.tie_abs_tol)
    pick = tied[np.lexsort((yaws[tied], np.round(np.abs(yaws[tied]), 9)))[0]]
    far = np.abs(wrap_angle(yaws[tied] - yaws[pick])) > np.radians(config.ambiguity_deg)
    return int(pick), bool(far.any())


def estimate_yaw(points: np.ndarray, scorer: YawScorer, config: YawConfig = YawConfig()) -> YawResult:
    """Best yaw of an object.

    points : (N, 3) the object in the gravity frame (N >= 3).
    scorer : rates (H, N', 3) float32 canonical candidates, lower is better.
    Returns a :class:`YawResult`; apply it with ``objects.canonicalize(..., yaw=result.yaw)``.
    """
    pts = as_array("points", points, np.float64, (None, 3))
    if len(pts) < 3:
        raise ValueError(f"estimate_yaw needs at least 3 points, got shape {pts.shape}")
    if not isinstance(scorer, YawScorer):
        raise InputError(f"scorer must have a score(candidates) method, got {type(scorer).__name__}")
    pts = resample(pts, config.max_points, config.seed, pad=False)
    yaws = yaw_hypotheses(pts, config)
    scores = _score(scorer, pts, yaws)
    if config.refine_steps:
        step = 2 * np.pi / config.n_hypotheses
        best = yaws[int(np.argmin(scores))]
        extra = wrap_angle(best + (np.arange(config.refine_steps) + 1) / (config.refine_steps + 1) * step - step / 2)
        yaws = np.concatenate([yaws, extra])
        scores = np.concatenate([scores, _score(scorer, pts, extra)])
    pick, ambiguous = _choose(yaws, scores, config)
    if ambiguous:
        logger.debug("yaw ambiguous: %d hypotheses tied, chose %.1f deg", int(np.sum(scores <= scores.min() * (1 + config.tie_rel_tol) + config.tie_abs_tol)), np.degrees(yaws[pick]))
    return YawResult(float(yaws[pick]), scores, yaws, ambiguous, pick)


def _score(scorer: YawScorer, pts: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    scores = np.asarray(scorer.score(candidate_points(pts, yaws)), np.float64).reshape(-1)
    if scores.shape != (len(yaws),):
        raise ValueError(f"scorer returned shape {scores.shape}, expected ({len(yaws)},)")
    if not np.all(np.isfinite(scores)):
        raise ValueError("scorer returned non-finite scores")
    return scores
