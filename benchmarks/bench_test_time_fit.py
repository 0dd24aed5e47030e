"""Benchmark of the test-time fit and the fit confidence on generated room scans; prints the numbers
and writes benchmarks/results/test_time_fit.md (atomically).

    OMP_NUM_THREADS=1 python benchmarks/bench_test_time_fit.py [--rooms 16] [--first-seed 0] [--threads 1]

Test set: ``--rooms`` generated rooms (``synth.scenes``: 3 furniture pieces each, walls, 4 views of
a 320x240 depth sensor with its noise, as the demo and the pipeline benchmark), seeds
``first-seed..``; every object with >= 200 scan points is cut out with the scanner's true
instance labels (so the front-end's segmentation errors stay out of this comparison), in the
gravity frame of the room (Z up, floor at 0, metres). Each object is fitted by the bundled model
(``models.fitting.Fitter``) three ways, side by side in one run:

* **network** — the chain before the test-time fit: retrieve, yaw search (pose), the network's
  deformation (the pipeline's default until this benchmark);
* **fit_1yaw** — the same, then the test-time fit of the top-5 candidates from the pose stage's
  yaw only (``TestTimeFitConfig(quarter_turns=False, footprint_starts=False)``: the fit's yaw stays
  within ±``max_yaw_deg`` of it), with what a scan file gives: the floor (support term), no cameras
  (no free-space term);
* **fit** — the pipeline's default now: the same with the default yaw starts (the pose stage's yaw,
  its quarter turns and the footprint's minimum-area-rectangle orientation with its quarter turns,
  pre-screened, the best start per candidate fitted, plus the pose stage's start when its
  pre-screen is within ``given_start_margin`` of the best);
* **fit_cats** (only with ``--category-candidates``) — "fit" with ``TestTimeFitConfig(category_candidates=True)``: the nearest source of
  every category the 5 candidates lack joins the pre-screen, the best 5 are fitted;
* **scene_hint** — the same with the viewpoint hint for room scans (``scene_viewpoint``: 1.5 m above
  the centre of the bounding box of the scan's object points; the refine stage's ``viewpoint_hint``);
* **cameras** — the same with the scanner's true camera positions and the view of every point.

Per object: chamfer ×10⁻² of the fitted mesh (the source's part meshes deformed and placed, 4096
area-uniform samples) against the complete truth shape (4096 samples), both in the truth shape's
canonical normalisation (bbox centre, unit diagonal) — the figure of ``scan2cad_jrd.demo`` — and
the same for the Poisson surface of the object's scan points; category right; yaw error modulo the
shape's rotational symmetry about Z (as in ``bench_yaw.py``); the test-time fit's wall time per object.

Yaw figures. ``yaw err median`` / ``within 15°`` of the first table: over every object, the error
modulo the truth's rotational symmetry order about Z (4: a quarter turn maps the truth samples onto
themselves within 2 % of the diagonal; 2: a half turn does; else 1). The "yaw, measured fairly"
table adds, per variant: the same figures over the objects whose reported category (the source's,
before the confidence's "unknown") is the true one and whose truth is not round — round-topped
tables (families pedestal and tripod, ``bench_yaw.ROUND_FAMILIES``) have no defined yaw and are
counted apart; and the cabinets' **180° flip rate**: the share of true cabinets whose raw yaw error
``wrap(yaw - true yaw)`` (not reduced by the symmetry order, which would hide a front/back flip of
a box cabinet) lies within 15° of 180°.

Calibration of the confidence (``models.confidence``): the features of every fit of the "fit"
variant (natural retrieval) plus, as wrong matches, the same objects fitted with a wrong category
hint (retrieval restricted to another category's sources); label = category right. The logistic
weights (ridge ``RIDGE``) are fitted on the rooms with even seeds and evaluated on the odd ones
(and refitted on all: the weights printed at the end). ``ConfidenceConfig`` no longer takes these:
they flagged 84 % of the objects the pipeline found in rooms, most of them rightly retrieved,
because this set's wrong matches are forced, not the pipeline's; it is calibrated on the
pipeline's own exports by ``calibrate_confidence.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch

from bench_yaw import ROUND_FAMILIES, sym_error, symmetry_order, wrap_deg
from provenance import header, publish
from scan2cad_jrd.export.meshes import deform_source_parts
from scan2cad_jrd.geometry.canonical import fit_normalization
from scan2cad_jrd.geometry.chamfer import chamfer_distance
from scan2cad_jrd.geometry.resample import resample
from scan2cad_jrd.geometry.surface import sample_surface
from scan2cad_jrd.models.confidence import FEATURES, ConfidenceConfig, confidence, fit_logistic, reliability_bins
from scan2cad_jrd.models.fitting import FitObject, Fitter, FittingConfig
from scan2cad_jrd.models.test_time_fit import TestTimeFitConfig, scene_viewpoint
from scan2cad_jrd.synth import scenes as scn
from scan2cad_jrd.synth.scanner import ScannerConfig
from scan2cad_jrd.geometry.poisson import PoissonConfig, poisson_samples

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "test_time_fit.md"
VARIANTS = ("network", "fit_1yaw", "fit", "scene_hint", "cameras")  # + "fit_cats" with --category-candidates
N_SAMPLES = 4096
RIDGE = 1.0  # the logistic fit's ridge: with ~80 fits and correlated features a weak one gave a
# free-space weight of the wrong sign


def room_objects(seed: int) -> List[dict]:
    """The visible objects of room ``seed``: points, view labels, cameras and truth."""
    cfg = scn.SceneConfig(n_objects_range=(3, 3), room_size_range=(3.5, 4.5), clutter_probability=0.0)
    rng = np.random.default_rng([int(seed), 1])
    scene = scn.compose_scene(cfg, int(rng.integers(2**31)))
    scan = scn.scan_scene(scene, 4, ScannerConfig(width=320, height=240), rng).scan
    cams = scan.world_from_camera[:, :3, 3]
    out = []
    for o in scene.objects:
        sel = scan.instance == o.instance_id
        if sel.sum() < 200:
            continue
        out.append({"room": seed, "instance": o.instance_id, "scene": scan.points[scan.instance >= 0], "category": o.category, "points": scan.points[sel],
                    "views": scan.view[sel], "cameras": cams, "truth": np.asarray(o.gt_points, np.float64),
                    "yaw": o.yaw, "family": o.source.meta.get("family", "")})
    return out


def _chamfer_e2(a: np.ndarray, b: np.ndarray) -> float:
    ta = torch.from_numpy(np.ascontiguousarray(a, np.float64))[None]
    tb = torch.from_numpy(np.ascontiguousarray(b, np.float64))[None]
    return float(chamfer_distance(ta, tb)) * 100.0


def mesh_e2(db, result, truth_n: np.ndarray, norm) -> float:
    parts = deform_source_parts(db.get(result.source_id), result.part_parameters, result.world_from_object)
    v = np.concatenate([p.vertices for p in parts])
    offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    f = np.concatenate([p.faces + o for p, o in zip(parts, offs)])
    return _chamfer_e2(norm.apply(sample_surface(v, f, N_SAMPLES, 0).points), truth_n)


def poisson_e2(points_n: np.ndarray, truth_n: np.ndarray) -> float:
    try:
        s = poisson_samples(points_n, PoissonConfig(n_samples=N_SAMPLES, seed=0))
    except (ValueError, RuntimeError):
        return float("nan")
    return float("nan") if s is None else _chamfer_e2(s, truth_n)


def yaw_of(m: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(m[1, 0], m[0, 0])))


def fit_objects(fitter: Fitter, objs: List[dict], wrong_hint: bool = False,
                one_yaw: Fitter = None, cats: Fitter = None) -> Dict[str, tuple]:
    """variant → (results, test-time fit seconds) of ``objs`` (one room); ``wrong_hint``: only the
    "fit" variant, each object with a wrong category hint; ``one_yaw``, ``cats``: the fitters of
    "fit_1yaw" and "fit_cats"."""
    plain, hinted, viewed = [], [], []
    scene = objs[0]["scene"]
    for o in objs:
        cat = None
        if wrong_hint:
            cats = [c for c in ("chair", "table", "cabinet") if c != o["category"]]
            cat = cats[(o["room"] + o["instance"]) % len(cats)]
        plain.append(FitObject.from_points(o["points"], np.eye(4), o["instance"], cat))
        hinted.append(FitObject.from_points(o["points"], np.eye(4), o["instance"], cat,
                                            viewpoints=scene_viewpoint(scene, o["points"])))
        viewed.append(FitObject.from_points(o["points"], np.eye(4), o["instance"], cat, viewpoints=o["cameras"],
                                            point_views=o["views"]))
    posed = fitter.pose(plain)
    out = {}
    for v in (("fit",) if wrong_hint else VARIANTS):
        fobjs = {"cameras": viewed, "scene_hint": hinted}.get(v, plain)
        t0 = time.perf_counter()
        fv = {"fit_1yaw": one_yaw, "fit_cats": cats}.get(v, fitter)
        res = fv.test_time_fit(fobjs, posed) if v != "network" else posed
        out[v] = (fitter.assess(fobjs, res), time.perf_counter() - t0)
    return out


def run(args) -> Dict:
    torch.set_num_threads(args.threads)
    base = Fitter.from_files(config=FittingConfig(test_time_fit=TestTimeFitConfig()))
    db = base.database
    one_yaw = Fitter(base.model, db, FittingConfig(test_time_fit=TestTimeFitConfig(quarter_turns=False,
                                                                                   footprint_starts=False)))
    cats = Fitter(base.model, db, FittingConfig(test_time_fit=TestTimeFitConfig(category_candidates=True)))
    rows, calib = [], []
    for seed in range(args.first_seed, args.first_seed + args.rooms):
        objs = room_objects(seed)
        if not objs:
            continue
        per_variant = fit_objects(base, objs, one_yaw=one_yaw, cats=cats)
        wrong = fit_objects(base, objs, wrong_hint=True)["fit"][0]
        for i, o in enumerate(objs):
            norm = fit_normalization(o["truth"])
            truth_n = resample(norm.apply(o["truth"]), N_SAMPLES, 0, pad=False)
            order = symmetry_order(o["truth"], 0.02)
            row = {"room": seed, "instance": o["instance"], "category": o["category"], "family": o["family"],
                   "n_points": int(len(o["points"])), "poisson": poisson_e2(norm.apply(o["points"]), truth_n),
                   "symmetry_order": order,
                   "round": o["category"] == "table" and o["family"] in ROUND_FAMILIES}
            for v, (res, secs) in per_variant.items():
                r = res[i]
                row[v] = {"mesh": mesh_e2(db, r, truth_n, norm), "category": r.source_category or r.category,
                          "source": r.source_id, "confidence": r.confidence, "match": r.match,
                          "yaw_error": sym_error(yaw_of(r.world_from_object) - np.degrees(o["yaw"]), order),
                          "yaw_diff": float(wrap_deg(yaw_of(r.world_from_object) - np.degrees(o["yaw"]))),
                          "seconds_per_object": secs / len(objs),
                          "features": {k: r.fit[k] for k in FEATURES}}
                if v == "fit":
                    calib.append({"room": seed, "right": row[v]["category"] == o["category"],
                                  "features": row[v]["features"]})
            w = wrong[i]
            calib.append({"room": seed, "right": (w.source_category or w.category) == o["category"],
                          "features": {k: w.fit[k] for k in FEATURES}})
            rows.append(row)
        print(f"room {seed}: {len(objs)} objects; running medians " + "; ".join(
            f"{v} mesh {np.median([r[v]['mesh'] for r in rows]):.3f}" for v in VARIANTS), flush=True)
    return {"rows": rows, "calibration": calib}


def _x(items) -> np.ndarray:
    return np.array([[it["features"][k] for k in FEATURES] for it in items], np.float64)


def calibrate(calib: List[dict]) -> Dict:
    train = [c for c in calib if c["room"] % 2 == 0]
    test = [c for c in calib if c["room"] % 2 == 1]
    out = {}
    w_train = fit_logistic(_x(train), np.array([c["right"] for c in train], float), l2=RIDGE) if train else None
    w_all = fit_logistic(_x(calib), np.array([c["right"] for c in calib], float), l2=RIDGE)
    out["weights_all"] = w_all.tolist()
    out["weights_train"] = None if w_train is None else w_train.tolist()
    for name, items, w in (("held-out (odd rooms)", test, w_train), ("all (refit)", calib, w_all)):
        if w is None or not items:
            continue
        cfg = ConfidenceConfig(weights=tuple(float(v) for v in w))
        conf = np.array([confidence(it["features"], cfg) for it in items])
        right = np.array([it["right"] for it in items])
        ok = conf >= cfg.ok_threshold
        bins = reliability_bins(conf, right)
        out[name] = {"n": int(len(items)), "n_right": int(right.sum()),
                     "precision_ok": float(right[ok].mean()) if ok.any() else float("nan"),
                     "recall_ok": float(ok[right].mean()) if right.any() else float("nan"),
                     "wrong_flagged": float((~ok[~right]).mean()) if (~right).any() else float("nan"),
                     "bins": bins}
    return out


def _med(xs) -> float:
    xs = [x for x in xs if np.isfinite(x)]
    return float(np.median(xs)) if xs else float("nan")


def report(data: Dict, cal: Dict, args, load0: float, load1: float) -> str:
    rows = data["rows"]
    lines = header("Test-time fit and fit confidence (generated rooms)", script=__file__, libraries=("torch",),
                   preset=f"rooms {args.rooms} from seed {args.first_seed}, {len(rows)} objects, torch threads "
                          f"{args.threads}, TestTimeFitConfig() defaults (k = 5)",
                   notes=[f"load average: {load0:.1f} at start, {load1:.1f} at the end (shared 2-core machine; "
                          "times move with the load, compare the ratios measured side by side in this run)",
                          "model: bundled default; objects cut out by the scanner's true instance labels (front-end "
                          "errors excluded); chamfer ×10⁻² vs the complete truth, truth-normalised, 4096 samples a side"])
    pois = [r["poisson"] for r in rows]
    lines += ["## Mesh vs complete truth", "",
              "| variant | median chamfer ×10⁻² | mean | median / network | category right | better than Poisson "
              "| median / Poisson | yaw err median ° | within 15° | fit s / object |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    med_def = _med([r["network"]["mesh"] for r in rows])
    for v in VARIANTS:
        m = [r[v]["mesh"] for r in rows]
        pairs = [(a, b) for a, b in zip(m, pois) if np.isfinite(a) and np.isfinite(b)]
        better = sum(a < b for a, b in pairs)
        yaw = [r[v]["yaw_error"] for r in rows]
        cat = sum(r[v]["category"] == r["category"] for r in rows)
        secs = np.mean([r[v]["seconds_per_object"] for r in rows])
        lines.append(f"| {v} | {_med(m):.3f} | {np.nanmean(m):.3f} | {_med(m) / med_def:.2f} | {cat}/{len(rows)} | "
                     f"{better}/{len(pairs)} ({better / max(1, len(pairs)):.0%}) | {_med(m) / _med(pois):.2f} | {_med(yaw):.1f} | "
                     f"{np.mean(np.asarray(yaw) <= 15):.0%} | {secs:.2f} |")
    lines += ["", f"Poisson surface of the scan points: median {_med(pois):.3f}, mean {np.nanmean(pois):.3f} "
              f"({sum(np.isfinite(pois))} reconstructions).", ""]
    n_round = sum(r["round"] for r in rows)
    cabinets = [r for r in rows if r["category"] == "cabinet"]
    lines += ["## Yaw, measured fairly", "",
              f"Round-topped tables (pedestal, tripod: yaw undefined) listed apart: {n_round} of {len(rows)} objects. "
              "'fair' = the objects whose reported category is right and whose truth is not round. Cabinet flips: "
              f"raw yaw error within 15° of 180°, over the {len(cabinets)} true cabinets.", "",
              "| variant | all: median ° | all: within 15° | fair: objects | fair: median ° | fair: within 15° "
              "| not round: median ° | not round: within 15° | cabinet 180° flips |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in VARIANTS:
        yaw = np.array([r[v]["yaw_error"] for r in rows])
        fair = np.array([r[v]["category"] == r["category"] and not r["round"] for r in rows], bool)
        notround = np.array([not r["round"] for r in rows], bool)
        flips = sum(abs(abs(r[v]["yaw_diff"]) - 180.0) <= 15.0 for r in cabinets)
        lines.append(f"| {v} | {_med(yaw):.1f} | {np.mean(yaw <= 15):.0%} | {int(fair.sum())} | {_med(yaw[fair]):.1f} | "
                     f"{np.mean(yaw[fair] <= 15) if fair.any() else float('nan'):.0%} | {_med(yaw[notround]):.1f} | "
                     f"{np.mean(yaw[notround] <= 15):.0%} | {flips}/{len(cabinets)} ({flips / max(1, len(cabinets)):.0%}) |")
    lines.append("")
    for v in VARIANTS[1:]:
        ratio = [r[v]["mesh"] / r["network"]["mesh"] for r in rows]
        lines.append(f"- {v}: per-object ratio to network, median {_med(ratio):.2f}; improved "
                     f"{sum(x < 0.95 for x in ratio)}, worse {sum(x > 1.05 for x in ratio)}, about equal "
                     f"{sum(0.95 <= x <= 1.05 for x in ratio)} of {len(ratio)}")
    by_cat = sorted({r["category"] for r in rows})
    lines += ["", "Per category, median chamfer ×10⁻² (" + " / ".join(VARIANTS) + " / Poisson):", ""]
    for c in by_cat:
        sel = [r for r in rows if r["category"] == c]
        lines.append(f"- {c} ({len(sel)}): " + " / ".join(f"{_med([r[v]['mesh'] for r in sel]):.3f}" for v in VARIANTS)
                     + f" / {_med([r['poisson'] for r in sel]):.3f}")
    lines += ["", "## Confidence calibration", "",
              f"{len(data['calibration'])} fits: the 'fit' variant's natural fits plus the same objects fitted with a "
              "wrong category hint (retrieval restricted to another category). Label: category right. Features "
              f"{', '.join(FEATURES)}; logistic weights (ridge {RIDGE:g}) fitted on the even rooms, evaluated on the odd "
              "ones.", "",
              "| set | fits | right | precision of 'ok' | recall of 'ok' | wrong flagged 'no good match' |",
              "|---|---:|---:|---:|---:|---:|"]
    for name in ("held-out (odd rooms)", "all (refit)"):
        if name in cal:
            c = cal[name]
            lines.append(f"| {name} | {c['n']} | {c['n_right']} | {c['precision_ok']:.2f} | {c['recall_ok']:.2f} | "
                         f"{c['wrong_flagged']:.2f} |")
    if "held-out (odd rooms)" in cal:
        lines += ["", "Reliability (held out): confidence bin → fits, share right, mean confidence", "",
                  "| bin | fits | right | mean confidence |", "|---|---:|---:|---:|"]
        for lo, n, acc, mc in cal["held-out (odd rooms)"]["bins"]:
            lines.append(f"| {lo:.1f}–{lo + 0.2:.1f} | {n} | {acc:.2f} | {mc:.2f} |")
    lines += ["", "Weights (bias, " + ", ".join(FEATURES) + "), refit on all: `"
              + ", ".join(f"{w:.3g}" for w in cal["weights_all"]) + "`", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rooms", type=int, default=16)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--category-candidates", action="store_true",
                    help="also the fit_cats variant (TestTimeFitConfig(category_candidates=True))")
    ap.add_argument("--dump", type=Path, default=None, help="also write the per-object figures as JSON here")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    global VARIANTS
    if args.category_candidates:
        VARIANTS = VARIANTS[:3] + ("fit_cats",) + VARIANTS[3:]
    data = run(args)
    cal = calibrate(data["calibration"])
    text = report(data, cal, args, load0, os.getloadavg()[0])
    if args.dump:
        args.dump.write_text(json.dumps({"data": data, "calibration": cal}, default=float, indent=1))
    publish(RESULTS, text)


if __name__ == "__main__":
    main()
