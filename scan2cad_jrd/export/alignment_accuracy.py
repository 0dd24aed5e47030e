"""Scan2CAD's alignment accuracy: predicted CAD placements against annotated ones, both files in
Scan2CAD's annotation format (:mod:`scan2cad_jrd.export.scan2cad_format`).

As Scan2CAD's benchmark (``Routines/Script/EvaluateBenchmark.py``) defines it:

* each model's pose is that of its box-centred CAD model in the scan frame,
  ``inv(M_scan) · M_cad · C(-center)``, split into translation ``t``, rotation ``q`` and scale ``s``;
* a prediction aligns an annotated model of the same category (``catid_cad``) when the
  translation error ``|t - t_gt|`` is at most 20 cm, the rotation error at most 20 degrees and the
  scale error ``100 * |mean(s / s_gt) - 1|`` at most 20 %;
* the rotation error is the angle of ``q_gt^-1 q`` taken modulo the annotated model's symmetry
  about the CAD up axis (+Y): the minimum over the 2 or 4 turns for ``__SYM_ROTATE_UP_2/4``; for
  ``__SYM_ROTATE_UP_INF`` the exact minimum over all turns (the benchmark samples 36 turns, 10
  degrees apart, so it can report up to 5 degrees more);
* predictions are taken in file order, each matched to the first still-unmatched annotated model
  of its scan and category it aligns with; accuracy = aligned / annotated, per scan, per category
  (class mean) and over all models (instance mean).

The benchmark also ignores predictions whose CAD model (``catid_cad`` + ``id_cad``) does not appear
in the scan's annotation (its ``cad_appearances.json`` limits); ``same_cad=True`` applies that rule.
By default only the category has to match, since our sources are not the annotation's CAD models.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.export.results import decompose_similarity
from scan2cad_jrd.export.scan2cad_format import SYMMETRY_FOLD, AlignedModel, ScanAnnotation, read_scan2cad


@dataclass(frozen=True)
class AlignmentConfig:
    """Scan2CAD's thresholds: translation_m (scan units, metres), rotation_deg, scale_percent;
    same_cad : also require the prediction's CAD model to appear in the annotated scan."""

    translation_m: float = 0.2
    rotation_deg: float = 20.0
    scale_percent: float = 20.0
    same_cad: bool = False

    def __post_init__(self) -> None:
        for name in ("translation_m", "rotation_deg", "scale_percent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class PoseError:
    """translation (scan units), rotation (degrees, modulo symmetry), scale (percent)."""

    translation: float
    rotation: float
    scale: float

    def within(self, config: AlignmentConfig) -> bool:
        return (self.translation <= config.translation_m and self.rotation <= config.rotation_deg
                and self.scale <= config.scale_percent)

    def to_json(self) -> Dict[str, float]:
        return {"translation": self.translation, "rotation_deg": self.rotation, "scale_percent": self.scale}


@dataclass
class AlignmentReport:
    """The evaluation of one result file against one annotation file.

    objects : one record per annotated model (scan, index, ids, aligned, the matched prediction's
    index and errors, else the errors of the closest prediction of its category);
    per_scan / per_category : ``{"n_good", "n_total", "accuracy"}``; instance_accuracy = all aligned
    / all annotated; class_accuracy = mean over categories; missing_scans : annotated scans the
    result does not hold (their models count as not aligned).
    """

    config: AlignmentConfig
    objects: List[Dict[str, Any]] = field(default_factory=list)
    per_scan: Dict[str, Dict[str, float]] = field(default_factory=dict)
    per_category: Dict[str, Dict[str, float]] = field(default_factory=dict)
    instance_accuracy: float = 0.0
    class_accuracy: float = 0.0
    n_good: int = 0
    n_total: int = 0
    missing_scans: List[str] = field(default_factory=list)

    def to_json(self) -> Dict[str, Any]:
        return {"thresholds": {"translation_m": self.config.translation_m, "rotation_deg": self.config.rotation_deg,
                               "scale_percent": self.config.scale_percent, "same_cad": self.config.same_cad},
                "n_good": self.n_good, "n_total": self.n_total, "instance_accuracy": self.instance_accuracy,
                "class_accuracy": self.class_accuracy, "per_scan": self.per_scan, "per_category": self.per_category,
                "missing_scans": self.missing_scans, "objects": self.objects}


def _pose(model: AlignedModel, scan: ScanAnnotation):
    return decompose_similarity(model.scan_from_centered_cad(scan.trs), tol=1e-5)


def rotation_error_deg(r_pred: np.ndarray, r_gt: np.ndarray, sym: str) -> float:
    """Angle (degrees) between two (3, 3) rotations of a CAD model, modulo its symmetry ``sym``
    about the CAD up axis (+Y, applied in CAD space: ``R_gt · R_y(k 360 / n)``)."""
    d = (Rotation.from_matrix(r_gt).inv() * Rotation.from_matrix(r_pred)).as_matrix()  # R_gt^T R_pred
    fold = SYMMETRY_FOLD[sym]
    if fold == 0:
        # max over theta of trace(R_y(theta)^T D) = D11 + |(D00 + D22, D02 - D20)|, in closed form
        best = d[1, 1] + np.hypot(d[0, 0] + d[2, 2], d[0, 2] - d[2, 0])
        return float(np.degrees(np.arccos(np.clip((best - 1.0) / 2.0, -1.0, 1.0))))
    turns = Rotation.from_rotvec(np.outer(2 * np.pi * np.arange(fold) / fold, [0.0, 1.0, 0.0]))
    angles = (turns.inv() * Rotation.from_matrix(d)).magnitude()  # R_y(k)^T D for every turn k
    return float(np.degrees(angles.min()))


def pose_error(pred: AlignedModel, pred_scan: ScanAnnotation, gt: AlignedModel, gt_scan: ScanAnnotation) -> PoseError:
    """The errors of one predicted model against one annotated model (the annotation's ``sym``)."""
    p, g = _pose(pred, pred_scan), _pose(gt, gt_scan)
    return PoseError(translation=float(np.linalg.norm(p.translation - g.translation)),
                     rotation=rotation_error_deg(p.rotation_matrix, g.rotation_matrix, gt.sym),
                     scale=float(100.0 * abs(np.mean(p.scale / g.scale) - 1.0)))


def _rate(good: int, total: int) -> Dict[str, float]:
    return {"n_good": good, "n_total": total, "accuracy": good / total if total else 0.0}


def evaluate_alignment(result: Sequence[ScanAnnotation], annotation: Sequence[ScanAnnotation],
                       config: AlignmentConfig = AlignmentConfig()) -> AlignmentReport:
    """Scan2CAD alignment accuracy of ``result`` against ``annotation`` (see the module docstring)."""
    if not annotation or not any(s.models for s in annotation):
        raise InputError("the annotation holds no aligned models to evaluate against")
    predicted = {s.id_scan: s for s in result}
    report = AlignmentReport(config=config)
    cat_good: Dict[str, int] = defaultdict(int)
    cat_total: Dict[str, int] = defaultdict(int)
    for gt_scan in annotation:
        pred_scan = predicted.get(gt_scan.id_scan)
        if pred_scan is None:
            report.missing_scans.append(gt_scan.id_scan)
        records = [{"id_scan": gt_scan.id_scan, "index": j, "id_cad": m.id_cad, "catid_cad": m.catid_cad,
                    "sym": m.sym, "aligned": False, "prediction": None, "error": None}
                   for j, m in enumerate(gt_scan.models)]
        unmatched = list(range(len(gt_scan.models)))
        allowed: Dict[tuple, int] = defaultdict(int)
        for m in gt_scan.models:
            allowed[(m.catid_cad, m.id_cad)] += 1
        used: Dict[tuple, int] = defaultdict(int)
        closest: Dict[int, tuple] = {}
        for k, pred in enumerate(pred_scan.models if pred_scan else ()):
            key = (pred.catid_cad, pred.id_cad)
            if config.same_cad:
                if used[key] >= allowed[key]:
                    continue
                used[key] += 1
            for j in list(unmatched):
                gt = gt_scan.models[j]
                if gt.catid_cad != pred.catid_cad:
                    continue
                err = pose_error(pred, pred_scan, gt, gt_scan)
                if j not in closest or err.translation < closest[j][1].translation:
                    closest[j] = (k, err)
                if err.within(config):
                    records[j].update(aligned=True, prediction=k, error=err.to_json())
                    unmatched.remove(j)
                    break
        for j in unmatched:
            if j in closest:
                records[j].update(prediction=closest[j][0], error=closest[j][1].to_json())
        good = sum(r["aligned"] for r in records)
        report.per_scan[gt_scan.id_scan] = _rate(good, len(records))
        for r in records:
            cat_total[r["catid_cad"]] += 1
            cat_good[r["catid_cad"]] += int(r["aligned"])
        report.objects.extend(records)
    report.per_category = {c: _rate(cat_good[c], cat_total[c]) for c in sorted(cat_total)}
    report.n_good = sum(cat_good.values())
    report.n_total = sum(cat_total.values())
    report.instance_accuracy = report.n_good / report.n_total
    report.class_accuracy = float(np.mean([v["accuracy"] for v in report.per_category.values()]))
    return report


def evaluate_alignment_files(result: PathLike, annotation: PathLike,
                             config: AlignmentConfig = AlignmentConfig()) -> AlignmentReport:
    """:func:`evaluate_alignment` of two Scan2CAD-format files (InputError naming a bad file)."""
    return evaluate_alignment(read_scan2cad(result), read_scan2cad(annotation), config)


def format_report(report: AlignmentReport, max_rows: Optional[int] = None) -> str:
    """A few lines of text: totals, per category, then the objects that did not align."""
    lines = [f"aligned {report.n_good} of {report.n_total} annotated models: instance accuracy "
             f"{report.instance_accuracy:.3f}, class accuracy {report.class_accuracy:.3f} (thresholds "
             f"{100 * report.config.translation_m:g} cm, {report.config.rotation_deg:g} deg, "
             f"{report.config.scale_percent:g} %)"]
    for cat, v in report.per_category.items():
        lines.append(f"  {cat}: {v['n_good']}/{v['n_total']} ({v['accuracy']:.3f})")
    if report.missing_scans:
        lines.append("  scans missing from the result: " + ", ".join(report.missing_scans))
    failed = [o for o in report.objects if not o["aligned"]]
    for o in failed[:max_rows]:
        e = o["error"]
        why = "no prediction of its category" if e is None else (
            f"closest: {100 * e['translation']:.1f} cm, {e['rotation_deg']:.1f} deg, {e['scale_percent']:.1f} %")
        lines.append(f"  not aligned: {o['id_scan']} #{o['index']} {o['catid_cad']}/{o['id_cad']} ({why})")
    return "\n".join(lines)
