"""Calibration of the fit confidence (``models.confidence``) on what the default pipeline exports
from generated rooms; writes benchmarks/results/confidence_calibration.md (atomically) and prints
the logistic weights that ``ConfidenceConfig.weights`` takes.

    OMP_NUM_THREADS=1 python benchmarks/calibrate_confidence.py [--rooms 16] [--first-seed 1000] [--work DIR] [--dump F]
        [--set STAGE.FIELD=JSON ...]   (a stage setting over the defaults, to calibrate another design)

Calibration set: ``--rooms`` generated rooms (seeds ``first-seed..``, disjoint from the seeds 0..19
of the pipeline and reconstructed-room benchmarks, which stay the test set), each twice, as in
``bench_reconstructed.py``: 4 depth-sensor views and a TSDF-fused reconstructed mesh. Both run
through the default pipeline (front-end segmentation included, so fragments, merged objects and
wall pieces are in the set as a user's scan gives them). Every exported object is one sample: its
features are the ``fit`` figures of its ``result.json`` record (:data:`FEATURES`), its label is 1
when it is matched to a truth object (``demo.evaluate_item``) and its retrieved source has that
object's category, else 0 (a wrong category, or a spurious object matched to no furniture).

The logistic weights (ridge ``RIDGE``) are fitted on the even-seed rooms and evaluated on the odd
ones, beside the weights in use (``ConfidenceConfig()``) on the same held-out objects; then refitted
on all rooms (the weights printed at the end). Figures per set: precision of "ok" (share right among
the objects called "ok"), recall of "ok" (share of the right ones called "ok"), share of the wrong
ones flagged "no good match", and "category right" as the benchmarks count it (found objects whose
reported category is the truth's, "unknown" never counting), over the found objects.

Why this set and not ``bench_test_time_fit.py``'s: that benchmark cuts objects out with the true
instance labels and adds artificially wrong fits (a wrong category hint), so its wrong matches are
not the pipeline's; calibrated there, the confidence flagged 43 of 59 found objects of the
reconstructed rooms "no good match", 23 of them rightly retrieved.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.demo import (evaluate_item, read_truth, synthetic_reconstructed_room_scan,  # noqa: E402
                               synthetic_room_scan)
from scan2cad_jrd.models.confidence import FEATURES, ConfidenceConfig, confidence, fit_logistic, reliability_bins  # noqa: E402
from scan2cad_jrd.pipeline.executors import SerialExecutor  # noqa: E402
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch  # noqa: E402

from bench_pipeline import make_rooms  # noqa: E402
from provenance import header, publish  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "confidence_calibration.md"
RIDGE = 1.0  # as bench_test_time_fit: a few hundred correlated samples; a weak ridge lets the
# coverage weights trade off against each other
KINDS = (("depth views", synthetic_room_scan), ("reconstructed", synthetic_reconstructed_room_scan))


def samples(folder: Path, kind: str, truths: Dict[str, Path]) -> List[dict]:
    """One record per exported object of the pipeline run in folder/out."""
    out = folder / "out"
    recs = []
    for name, tpath in truths.items():
        rpath = out / name / "result.json"
        if not rpath.is_file():
            continue
        ev = evaluate_item(out / name, read_truth(tpath))
        found = {o.instance: o for o in ev.objects if o.found}
        for obj in json.loads(rpath.read_text(encoding="utf-8"))["objects"]:
            e = found.get(int(obj["instance"]))
            src_cat = obj.get("source_category") or obj.get("category")
            recs.append({"kind": kind, "room": int(name.split("_")[1]), "instance": int(obj["instance"]),
                         "found": e is not None, "truth_category": e.truth_category if e else None,
                         "source_category": src_cat, "right": bool(e is not None and src_cat == e.truth_category),
                         "better_than_poisson": bool(e is not None and e.chamfer_mesh_e2 < e.chamfer_poisson_e2),
                         "confidence_in_use": obj.get("confidence"), "fit": obj.get("fit", {})})
    return recs


def _x(recs) -> np.ndarray:
    return np.array([[r["fit"][k] for k in FEATURES] for r in recs], np.float64)


def scores(recs: List[dict], cfg: ConfidenceConfig) -> dict:
    conf = np.array([confidence({k: r["fit"][k] for k in FEATURES}, cfg) for r in recs])
    right = np.array([r["right"] for r in recs], bool)
    found = np.array([r["found"] for r in recs], bool)
    ok = conf >= cfg.ok_threshold
    bins = reliability_bins(conf, right)
    nan = float("nan")
    return {"n": int(len(recs)), "n_right": int(right.sum()), "n_found": int(found.sum()),
            "precision_ok": float(right[ok].mean()) if ok.any() else nan,
            "recall_ok": float(ok[right].mean()) if right.any() else nan,
            "wrong_flagged": float((~ok[~right]).mean()) if (~right).any() else nan,
            "category_right": float((ok & right)[found].mean()) if found.any() else nan,
            "retrieved_right": float(right[found].mean()) if found.any() else nan,
            "flagged_found": float((~ok)[found].mean()) if found.any() else nan,
            "brier": float(np.mean((conf - right) ** 2)) if len(recs) else nan, "bins": bins}


def weights_of(recs: List[dict]) -> ConfidenceConfig:
    w = fit_logistic(_x(recs), np.array([r["right"] for r in recs], float), l2=RIDGE)
    return ConfidenceConfig(weights=tuple(float(v) for v in w))


def report(recs: List[dict], argv=None, args=None) -> str:
    train = [r for r in recs if r["room"] % 2 == 0]
    test = [r for r in recs if r["room"] % 2 == 1]
    in_use, fitted = ConfidenceConfig(), weights_of(train)
    refit = weights_of(recs)
    lines = header("Fit confidence calibrated on the pipeline's exports", script=__file__, argv=argv,
                   libraries=("open3d", "torch"), preset=f"rooms {args.rooms} per kind, seeds {args.first_seed}..",
                   notes=["model: bundled default; database: built-in default; pipeline: defaults"
                          + (f" with {', '.join(args.set)}" if args.set else ""),
                          f"samples: every exported object; label: matched to a truth object and its source's "
                          f"category is the truth's; features {', '.join(FEATURES)}; ridge {RIDGE:g}"])
    lines += ["| weights | evaluated on | objects | right | found | precision of 'ok' | recall of 'ok' | "
              "wrong flagged | category right (found) | flagged (found) | Brier |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rows = [("in use before", "odd rooms", test, in_use), ("fitted on even rooms", "odd rooms", test, fitted),
            ("in use before", "all", recs, in_use), ("refit on all", "all (in sample)", recs, refit)]
    for kind, _ in KINDS:
        sub = [r for r in test if r["kind"] == kind]
        rows += [("in use before", f"odd rooms, {kind}", sub, in_use), ("fitted on even rooms", f"odd rooms, {kind}", sub, fitted)]
    for name, on, items, cfg in rows:
        if not items:
            continue
        s = scores(items, cfg)
        lines.append(f"| {name} | {on} | {s['n']} | {s['n_right']} | {s['n_found']} | {s['precision_ok']:.2f} | "
                     f"{s['recall_ok']:.2f} | {s['wrong_flagged']:.2f} | {s['category_right']:.2f} "
                     f"(retrieved {s['retrieved_right']:.2f}) | {s['flagged_found']:.2f} | {s['brier']:.3f} |")
    lines += ["", "Reliability of the weights fitted on the even rooms, on the odd rooms: confidence bin → objects, "
              "share right, mean confidence", "", "| bin | objects | right | mean confidence |", "|---|---:|---:|---:|"]
    for lo, n, acc, mc in scores(test, fitted)["bins"]:
        lines.append(f"| {lo:.1f}–{lo + 0.2:.1f} | {n} | {acc:.2f} | {mc:.2f} |")
    lines += ["", "Weights (bias, " + ", ".join(FEATURES) + "):", "",
              "- in use before: `" + ", ".join(f"{w:.3g}" for w in in_use.weights) + "`",
              "- fitted on the even rooms: `" + ", ".join(f"{w:.3g}" for w in fitted.weights) + "`",
              "- refit on all (for `ConfidenceConfig.weights`): `" + ", ".join(f"{w:.3g}" for w in refit.weights) + "`", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rooms", type=int, default=16)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--dump", type=Path, default=None, help="also write the per-object records as JSON here")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.FIELD=JSON",
                    help="a stage setting laid over the default pipeline (e.g. refine.viewpoint_hint=true)")
    args = ap.parse_args()
    settings: Dict[str, dict] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        stage, _, name = key.partition(".")
        settings.setdefault(stage, {})[name] = json.loads(value)
    work = args.work or Path(tempfile.mkdtemp(prefix="calibrate_confidence_"))
    recs = []
    for kind, make in KINDS:
        folder = work / kind.replace(" ", "_")
        t0 = time.perf_counter()
        truths = make_rooms(folder, args.rooms, make, args.first_seed)
        print(f"{kind}: {len(truths)} rooms ready in {time.perf_counter() - t0:.0f} s; pipeline", flush=True)
        shutil.rmtree(folder / "out", ignore_errors=True)
        run_batch([folder / "scans"], folder / "out", executor=SerialExecutor(),
                  options=RunOptions(progress=False, write_index=False, stage_settings=settings))
        recs += samples(folder, kind, truths)
        print(f"{kind}: {len(recs)} objects so far", flush=True)
    if args.dump:
        args.dump.write_text(json.dumps(recs, indent=1, default=float))
    text = report(recs, args=args)
    publish(RESULTS, text)
    print(text)
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
