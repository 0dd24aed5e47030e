"""Benchmark of the scan front-end's yaw estimation with the bundled trained model; prints the numbers
and writes them to benchmarks/results/yaw.md (atomically).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_yaw.py [--per-category 10] [--seed 800000]
        [--views 2] [--category-hints] [--threads 1]

Test set: ``per_category`` procedural chairs, tables and cabinets with generator seeds ``seed + i``
(unseen: the bundled model's database uses seeds from 0), each scanned partially by
``synth.scenes.scan_object`` (floor on, sensor noise on, 320x240); the object's points (instance 0,
not outliers) are turned by a known random yaw about +Z through the object's XY centre, and
``frontend.yaw.estimate_yaw`` with the pipeline's ``ModelFitScorer`` (retrieve + deform the top-1,
one-sided chamfer) picks the yaw. The error is taken modulo each shape's rotational symmetry about
Z, found numerically on its complete surface samples (90 and 180 deg turns, chamfer below
``--sym-tol`` of the bounding-box diagonal); round-topped tables (families pedestal / tripod) are
fully symmetric and left out of the error statistics (counted separately) unless ``--no-round``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from provenance import header
from scan2cad_jrd.geometry.surface import sample_surface
from scan2cad_jrd.geometry.transforms import rotation_z

ROOT = Path(__file__).resolve().parents[1]
ROUND_FAMILIES = ("pedestal", "tripod")




def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance between (N, 3) and (M, 3)."""
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def symmetry_order(samples: np.ndarray, rel_tol: float) -> int:
    """Rotational symmetry order about the vertical axis through the XY box centre: 4 when a 90 deg
    turn maps the samples (N, 3) onto themselves (chamfer < rel_tol * diagonal), else 2 for 180 deg,
    else 1."""
    lo, hi = samples.min(0), samples.max(0)
    c = np.r_[(lo[:2] + hi[:2]) / 2, 0.0]
    tol = rel_tol * float(np.linalg.norm(hi - lo))
    centred = samples - c
    for order, ang in ((4, np.pi / 2), (2, np.pi)):
        if _chamfer(centred @ rotation_z(ang).T, centred) < tol:
            return order
    return 1


def wrap_deg(a):
    return (np.asarray(a, np.float64) + 180.0) % 360.0 - 180.0


def sym_error(diff_deg: float, order: int) -> float:
    """min over k of |wrap(diff - k * 360 / order)| in degrees."""
    ks = np.arange(order)
    return float(np.min(np.abs(wrap_deg(diff_deg - ks * 360.0 / order))))


def _stats(errs):
    e = np.asarray(errs, np.float64)
    if len(e) == 0:
        return {"n": 0}
    return {"n": len(e), "median": float(np.median(e)), "mean": float(e.mean()),
            "within15": float(np.mean(e <= 15.0)), "within30": float(np.mean(e <= 30.0))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=10)
    ap.add_argument("--seed", type=int, default=800000)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--sym-tol", type=float, default=0.01, help="symmetry chamfer tolerance / bbox diagonal")
    ap.add_argument("--category-hints", action="store_true", help="restrict retrieval to the true category")
    ap.add_argument("--no-round", action="store_true", help="do not treat pedestal/tripod tables as fully symmetric")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "yaw.md")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from scan2cad_jrd.frontend.yaw import TemplateChamferScorer, YawConfig, estimate_yaw
    from scan2cad_jrd.geometry.canonical import normalize_points
    from scan2cad_jrd.io.atomic import write_text_atomic
    from scan2cad_jrd.models.fitting import ModelFitScorer
    from scan2cad_jrd.models.loading import load_model
    from scan2cad_jrd.synth.scanner import ScannerConfig
    from scan2cad_jrd.synth.scenes import generated_source, scan_object

    t0 = time.perf_counter()
    loaded = load_model(None)
    db = loaded.recorded_database()
    prep = loaded.prepared(db)
    t_load = time.perf_counter() - t0
    print(f"model {loaded.path.name}, {len(prep.source_ids)} sources prepared in {t_load:.1f} s", flush=True)
    cats_arr = np.array(prep.categories)
    yaw_cfg = YawConfig()
    scan_cfg = ScannerConfig(width=args.width, height=args.height, n_threads=args.threads)

    rows = []
    sign_check = None
    t_yaw = 0.0
    for ci, cat in enumerate(("chair", "table", "cabinet")):
        for i in range(args.per_category):
            gseed = args.seed + i
            src = generated_source(cat, gseed)
            family = src.meta.get("family", "?")
            v, f, _ = src.merged_mesh()
            samples = sample_surface(v, f, 4000, gseed).points
            order = symmetry_order(samples, args.sym_tol)
            full = (cat == "table" and family in ROUND_FAMILIES and not args.no_round)
            scan = scan_object(src, args.views, scan_cfg, seed=np.random.default_rng([gseed, ci, 1]), floor=True)
            pts = scan.points[(scan.instance == 0) & ~scan.outlier]
            rng = np.random.default_rng([gseed, ci, 2])
            true = float(rng.uniform(-np.pi, np.pi))
            lo, hi = samples.min(0), samples.max(0)
            c = np.r_[(lo[:2] + hi[:2]) / 2, 0.0]
            turned = (pts - c) @ rotation_z(true).T + c
            if sign_check is None and order == 1:
                # known-answer sign check: the reference scorer with the exact complete shape
                ref = estimate_yaw(turned, TemplateChamferScorer(normalize_points(samples)[0]),
                                   YawConfig(refine_steps=8))
                sign_check = (np.degrees(true), np.degrees(ref.yaw))
            allowed = (cats_arr == cat) if args.category_hints else None
            t1 = time.perf_counter()
            yr = estimate_yaw(turned, ModelFitScorer(loaded, prep, allowed), yaw_cfg)
            t_yaw += time.perf_counter() - t1
            est, tr = float(np.degrees(yr.yaw)), float(np.degrees(true))
            rows.append(dict(cat=cat, family=family, order=order, full=full, n=len(pts), true=tr, est=est,
                             err_plus=sym_error(est + tr, order), err_minus=sym_error(est - tr, order),
                             flip_plus=sym_error(est + tr + 180.0, order), ambiguous=yr.ambiguous))
            r = rows[-1]
            print(f"{cat:8s} {family:10s} seed {gseed} order {order}{' round' if full else ''} pts {len(pts):6d} "
                  f"true {tr:7.1f} est {est:7.1f} err(est+true) {r['err_plus']:6.1f} err(est-true) {r['err_minus']:6.1f}",
                  flush=True)

    if sign_check is not None:
        tr, es = sign_check
        plus_ok = sym_error(es + tr, 1) < sym_error(es - tr, 1)
    else:  # no asymmetric shape: fall back to the convention with the lower median
        plus_ok = np.median([r["err_plus"] for r in rows]) <= np.median([r["err_minus"] for r in rows])
    key = "err_plus" if plus_ok else "err_minus"
    convention = "est + true" if plus_ok else "est - true"
    for r in rows:
        r["err"] = r[key]

    scored = [r for r in rows if not r["full"]]
    overall = _stats([r["err"] for r in scored])
    per_cat = {c: _stats([r["err"] for r in scored if r["cat"] == c]) for c in ("chair", "table", "cabinet")}
    flip_pool = [r for r in scored if r["order"] == 1]
    flip_rate = float(np.mean([r["err"] > 150.0 for r in flip_pool])) if flip_pool else float("nan")
    other_conv = _stats([r["err_minus" if plus_ok else "err_plus"] for r in scored])

    def fmt(s):
        if s["n"] == 0:
            return "| 0 | - | - | - | - |"
        return (f"| {s['n']} | {s['median']:.1f} | {s['mean']:.1f} | {100 * s['within15']:.0f}% | "
                f"{100 * s['within30']:.0f}% |")

    orders = {o: sum(1 for r in rows if r["order"] == o and not r["full"]) for o in (1, 2, 4)}
    lines = header(
        "Yaw estimation (front-end + bundled model)", script=__file__, argv=argv, libraries=("torch", "numpy"),
        preset=f"{args.per_category} shapes per category (chair, table, cabinet), generator seeds "
        f"{args.seed}..{args.seed + args.per_category - 1}; `scan_object` with {args.views} views at "
        f"{args.width}x{args.height}, default sensor noise, floor on; object points = instance 0 and not outlier, "
        f"turned by a uniform random yaw about +Z through the object's XY centre; `estimate_yaw` with default "
        f"`YawConfig` ({yaw_cfg.n_hypotheses} uniform + 4 principal-axis hypotheses, max {yaw_cfg.max_points} points) "
        f"and `ModelFitScorer` (bundled `{loaded.path.name}`, {len(prep.source_ids)} sources, category hints "
        f"{'on' if args.category_hints else 'off'}). Symmetry order about Z from complete surface samples "
        f"(4000 pts; 90/180 deg turn accepted when chamfer < {args.sym_tol} x bbox diagonal); round-topped tables "
        f"(pedestal/tripod) {'treated as fully symmetric and left out of the statistics' if not args.no_round else 'scored normally'}.")
    lines += [
        f"Sign convention: {('checked on the first asymmetric case with the reference `TemplateChamferScorer` on the exact complete shape: applied yaw %.1f deg, estimated %.1f deg, so ' % sign_check) if sign_check else 'no asymmetric case; chosen by lower median: '}"
        f"the estimator returns the turn that brings the object back to the canonical frame, i.e. "
        f"error = min_k |wrap({convention} - k*360/order)|. (With the opposite sign the median would be "
        f"{other_conv.get('median', float('nan')):.1f} deg.)", "",
        f"Scored shapes: {len(scored)} (symmetry order 1: {orders[1]}, 2: {orders[2]}, 4: {orders[4]}); "
        f"fully symmetric round tables left out: {sum(r['full'] for r in rows)}.", "",
        "| set | n | median err (deg) | mean err (deg) | <= 15 deg | <= 30 deg |",
        "|---|---|---|---|---|---|",
        "| all " + fmt(overall),
        *[f"| {c} " + fmt(s) for c, s in per_cat.items()],
        "",
        f"180-deg flip rate (error > 150 deg, over the {len(flip_pool)} shapes without 180-deg symmetry): "
        f"{100 * flip_rate:.0f}%" if flip_pool else "180-deg flip rate: no asymmetric shapes",
        "",
        f"Ambiguous results (tied hypotheses): {sum(r['ambiguous'] for r in rows)} / {len(rows)}. "
        f"Timing: model + sources {t_load:.1f} s; estimate_yaw {t_yaw / max(len(rows), 1):.2f} s per object "
        f"({len(rows)} objects).", "",
        "## Per shape", "",
        "| category | family | order | points | true (deg) | est (deg) | error (deg) |",
        "|---|---|---|---|---|---|---|",
        *[f"| {r['cat']} | {r['family']} | {'round' if r['full'] else r['order']} | {r['n']} | {r['true']:.1f} | "
          f"{r['est']:.1f} | {r['err']:.1f} |" for r in rows],
        "",
    ]
    text = "\n".join(lines)
    print(text)
    write_text_atomic(args.out, text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
