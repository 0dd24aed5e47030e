"""Honest fit confidence: how likely a fitted CAD model is the right object, and "no good match".

Per object, from the fitted shape (canonical units: the scanned object's diagonal is 1):

* ``coverage@t`` — share of the scan points within ``t`` of the shape (``t`` = 2 % and 5 % of the
  object's diagonal): a right model explains the whole scan;
* ``violating_share`` — share of the shape's samples lying in space the sensor saw through
  (:mod:`scan2cad_jrd.geometry.free_space`): a wrong, bulky model fills it;
* ``size_d2`` — how unusual the fitted model's size is for its category: the mean squared z-score of
  (longer footprint side, shorter footprint side, height), log metres, against the database's
  sources of that category (:class:`CategorySizes`; 0 when the scan's metric scale is unknown);
* ``log_chamfer`` — log10 of the mean squared scan → shape distance.

The confidence is a logistic model of these features, ``σ(w · [1, cov@0.02, cov@0.05,
violating_share, size_d2, log_chamfer])``, whose weights were fitted on generated scans with known
truth (the default pipeline's exports from generated rooms, right vs wrong category;
``benchmarks/calibrate_confidence.py`` fits them and writes the calibration). An object whose
confidence is below ``ok_threshold`` is "no good match": its category is reported as "unknown" instead of a confident wrong one. A scan whose objects are all
implausibly sized for every category (``size_d2`` above ``implausible_size_d2`` for each) gets a
warning (:func:`scan_size_warning`): wrong units are the usual cause; :func:`plausible_scale` gives
the uniform factor that would make an object most plausible for a category.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

FEATURES = ("coverage@0.02", "coverage@0.05", "violating_share", "size_d2", "log_chamfer")


@dataclass(frozen=True)
class ConfidenceConfig:
    """weights : logistic weights of ``[1, *FEATURES]``, calibrated on what the default pipeline
    exports from generated rooms (``benchmarks/calibrate_confidence.py``, ridge 1.0; 16 rooms of 4
    depth views and the same 16 as TSDF-reconstructed meshes, seeds 1000-1015, disjoint from the
    benchmarks' 0-19; 119 exported objects, front-end fragments and wall pieces included, label =
    matched to a truth object with the source's category right, 53 right; the free-space share
    from the refine stage's room viewpoint hint). Held out (weights fitted on the even rooms,
    scored on the odd ones): "ok" right for 57 %, 87 % of the right ones "ok", 58 % of the wrong
    ones flagged, Brier 0.169; the weights before (fitted by ``bench_test_time_fit.py`` on objects
    cut out by true labels plus artificially wrong category hints) flagged 84 % of the found
    objects, 97 % of the wrong ones but also 75 % of the right ones (Brier 0.197). Checked again
    on the same rooms after the front end's remnant rules (fewer spurious pieces; 103 exported, 55
    right; benchmarks/results/confidence_calibration.md): these weights, held out on the odd rooms,
    Brier 0.186 against 0.210 for weights refitted on the even rooms, 31 % of the found objects
    flagged, so they stay. Extra features
    (mesh→scan precision at 2 %, log point count, log size) did not lower the held-out Brier score
    (0.164-0.171 against 0.168, without the viewpoint hint); ok_threshold : confidence below this is "no
    good match";
    size_min_log_std : floor of a category's log-size spread (a category of near-identical sources
    would otherwise call every real object implausible); implausible_size_d2 : ``size_d2`` above
    this is implausible for a category; coverage_thresholds : the coverage distances (fractions
    of the object's diagonal), matching the first two features."""

    weights: Tuple[float, ...] = (-3.25, 0.582, 0.264, -0.361, -0.297, -1.14)
    ok_threshold: float = 0.5
    size_min_log_std: float = 0.15
    implausible_size_d2: float = 9.0
    coverage_thresholds: Tuple[float, float] = (0.02, 0.05)

    def __post_init__(self) -> None:
        if len(self.weights) != len(FEATURES) + 1:
            raise ValueError(f"weights must have {len(FEATURES) + 1} values (bias + {FEATURES}), got {len(self.weights)}")
        if not 0 < self.ok_threshold < 1 or not self.size_min_log_std > 0 or not self.implausible_size_d2 > 0:
            raise ValueError("need 0 < ok_threshold < 1, size_min_log_std > 0 and implausible_size_d2 > 0")
        if len(self.coverage_thresholds) != 2 or not all(t > 0 for t in self.coverage_thresholds):
            raise ValueError(f"coverage_thresholds must be two positive distances, got {self.coverage_thresholds}")


class CategorySizes(NamedTuple):
    """categories : C names; mean, std : (C, 3) float64 of the log size features (longer footprint
    side, shorter footprint side, height; log metres) over each category's sources."""

    categories: List[str]
    mean: np.ndarray
    std: np.ndarray

    def index(self, category: str) -> Optional[int]:
        return self.categories.index(category) if category in self.categories else None


def size_features(extents: np.ndarray) -> np.ndarray:
    """(..., 3) float64 log size features of bounding-box extents (..., 3) (x, y, z; > 0): log of the
    longer and the shorter footprint side and of the height (invariant to quarter turns)."""
    e = np.maximum(np.asarray(extents, np.float64), 1e-9)
    return np.log(np.stack([np.maximum(e[..., 0], e[..., 1]), np.minimum(e[..., 0], e[..., 1]), e[..., 2]], -1))


def category_sizes(categories: Sequence[str], extents: np.ndarray, config: ConfidenceConfig = ConfidenceConfig()) -> CategorySizes:
    """The size statistics of sources with ``categories`` (N,) and ``extents`` (N, 3) (metres; rows
    with non-finite extents are left out)."""
    ext = np.asarray(extents, np.float64)
    cats = np.asarray(list(categories))
    ok = np.all(np.isfinite(ext) & (ext > 0), axis=1)
    names = sorted(set(cats[ok].tolist()))
    feats = size_features(ext[ok]) if ok.any() else np.zeros((0, 3))
    mean = np.array([feats[cats[ok] == c].mean(0) for c in names]).reshape(-1, 3)
    std = np.array([feats[cats[ok] == c].std(0) for c in names]).reshape(-1, 3)
    return CategorySizes(names, mean, np.maximum(std, config.size_min_log_std))


def size_d2(sizes: CategorySizes, extents_m: np.ndarray) -> np.ndarray:
    """(C,) float64 mean squared z-score of an object's size features (extents (3,) metres) per
    category of ``sizes``."""
    f = size_features(extents_m)
    return (((f[None] - sizes.mean) / sizes.std) ** 2).mean(1)


def plausible_scale(sizes: CategorySizes, category: str, extents: np.ndarray) -> float:
    """The uniform factor ``s`` that makes an object of bounding-box ``extents`` (3,) (x, y, z in any
    unit, > 0) most plausible for ``category``: the minimiser of ``size_d2(sizes, s * extents)`` for
    that category. A uniform scale adds ``log s`` to every log size feature, so the minimiser is the
    closed form ``log s = sum((mean - f) / std²) / sum(1 / std²)``. ValueError when ``sizes`` has no
    ``category`` or the extents are not three positive finite numbers."""
    ci = sizes.index(category)
    if ci is None:
        raise ValueError(f"no size statistics for category {category!r} (have {sizes.categories})")
    e = np.asarray(extents, np.float64)
    if e.shape != (3,) or not np.all(np.isfinite(e) & (e > 0)):
        raise ValueError(f"extents must be 3 positive finite numbers, got {extents!r}")
    w = 1.0 / sizes.std[ci] ** 2
    return float(np.exp(np.sum((sizes.mean[ci] - size_features(e)) * w) / np.sum(w)))


def confidence(features: Dict[str, float], config: ConfidenceConfig = ConfidenceConfig()) -> float:
    """The calibrated confidence in [0, 1] of one fit's ``features`` (the keys of :data:`FEATURES`)."""
    missing = [k for k in FEATURES if k not in features]
    if missing:
        raise ValueError(f"confidence needs the features {list(FEATURES)}, missing {missing}")
    x = np.array([1.0] + [float(features[k]) for k in FEATURES])
    z = float(np.dot(np.asarray(config.weights, np.float64), x))
    return float(1.0 / (1.0 + np.exp(-np.clip(z, -60.0, 60.0))))


def verdict(conf: float, config: ConfidenceConfig = ConfidenceConfig()) -> str:
    """"ok" when ``conf`` reaches ``ok_threshold``, else "no good match"."""
    return "ok" if conf >= config.ok_threshold else "no good match"


def scan_size_warning(best_size_d2: Sequence[float], config: ConfidenceConfig = ConfidenceConfig()) -> Optional[str]:
    """The warning of a scan whose objects (their smallest ``size_d2`` over all categories) are all
    implausibly sized, or None."""
    vals = [float(v) for v in best_size_d2 if np.isfinite(v)]
    if not vals or min(vals) <= config.implausible_size_d2:
        return None
    return (f"all {len(vals)} object(s) are implausibly sized for every category of the database (size z-score² "
            f">= {min(vals):.1f} > {config.implausible_size_d2:g}): check the scan's units")


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50) -> np.ndarray:
    """Weights (F + 1,) of a logistic regression of labels ``y`` (M,) in {0, 1} on features
    ``x`` (M, F) (bias first), by Newton's method with a small ridge ``l2`` (not on the bias); used
    to calibrate :attr:`ConfidenceConfig.weights`."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.ndim != 2 or y.shape != (len(x),):
        raise ValueError(f"need x (M, F) and y (M,), got {x.shape}, {y.shape}")
    a = np.concatenate([np.ones((len(x), 1)), x], 1)
    w = np.zeros(a.shape[1])
    reg = np.full(a.shape[1], l2)
    reg[0] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(a @ w, -60, 60)))
        grad = a.T @ (p - y) + reg * w
        hess = (a * (p * (1 - p))[:, None]).T @ a + np.diag(reg + 1e-9)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return w


def reliability_bins(conf: np.ndarray, right: np.ndarray, width: float = 0.2) -> List[Tuple[float, int, float, float]]:
    """The reliability table of confidences ``conf`` (M,) in [0, 1] against outcomes ``right`` (M,)
    bool: per bin ``[lo, lo + width)`` (the last one closed at 1) ``(lo, count, share right, mean
    confidence)``, NaN shares for an empty bin; a calibrated confidence has share ≈ mean."""
    conf = np.asarray(conf, np.float64)
    right = np.asarray(right, bool)
    if conf.shape != right.shape or conf.ndim != 1:
        raise ValueError(f"need conf (M,) and right (M,), got {conf.shape}, {right.shape}")
    bins = []
    for lo in np.arange(0, 1, width):
        last = lo + width >= 1 - 1e-9
        sel = (conf >= lo) & ((conf <= 1.0) if last else (conf < lo + width))
        bins.append((float(lo), int(sel.sum()), float(right[sel].mean()) if sel.any() else float("nan"),
                     float(conf[sel].mean()) if sel.any() else float("nan")))
    return bins


__all__ = ["FEATURES", "ConfidenceConfig", "CategorySizes", "size_features", "category_sizes", "size_d2",
           "plausible_scale", "confidence", "verdict", "scan_size_warning", "fit_logistic", "reliability_bins"]
