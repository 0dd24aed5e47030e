"""Benchmark: the whole scan_to_cad pipeline on generated room scans; prints the numbers and writes
benchmarks/results/pipeline.md (atomically).

    .venv/bin/python benchmarks/bench_pipeline.py [--scans 20] [--flatness-items 40]
        [--throughput-items 8] [--model M --db DB] [--quick] [--work DIR]

1. quality and time (serial, in this process): ``--scans`` rooms (3 pieces of furniture each, 4 views
   of a 320x240 depth sensor, walls, sensor noise): objects found vs the truth (visible = at least
   200 scan points on it), chamfer ×10⁻² of the exported meshes against the complete ground-truth
   shapes (each in its truth shape's canonical normalisation, 4096 samples a side) next to the
   Poisson surface of the object's own scan points and the scan points themselves; wall time per
   scan and per stage; peak RSS (``resource.getrusage``).
2. memory flatness: ``--flatness-items`` items (the rooms repeated under new names) with 2 local
   worker processes; the workers' total RSS sampled every 0.5 s (psutil), second quarter of the run
   (after the warm-up quarter) vs the last quarter.
3. throughput on the same ``--throughput-items`` items: LocalExecutor(2 workers) vs Dask
   LocalCluster(2 workers), side by side in one run (ratio).

The dev machine has 2 CPU cores shared with other engineers: absolute times move with their load
(the load average is recorded); compare ratios measured in one run. --quick is a smoke run (2 scans,
4 flatness items, 2 throughput items).
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.demo import evaluate_item, read_truth, synthetic_room_scan, write_truth  # noqa: E402
from scan2cad_jrd.io.points import write_points  # noqa: E402
from scan2cad_jrd.pipeline.executors import DaskExecutor, LocalExecutor, SerialExecutor  # noqa: E402
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch  # noqa: E402

from provenance import header, publish  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "pipeline.md"
STAGES = ["read", "denoise", "support", "segment", "canonicalise", "retrieve_deform", "pose", "refine", "export", "report"]


def _load() -> float:
    return os.getloadavg()[0]


def make_rooms(folder: Path, n: int, make_scan: Callable = synthetic_room_scan, first_seed: int = 0) -> Dict[str, Path]:
    """n room scans ``room_<seed>.ply`` (``make_scan(seed)``, seeds ``first_seed..``) in folder/scans and their
    truths in folder/truth (kept when present)."""
    truths = {}
    for seed in range(first_seed, first_seed + n):
        name = f"room_{seed:03d}"
        ply = folder / "scans" / f"{name}.ply"
        truth = folder / "truth" / f"{name}.npz"
        if not (ply.is_file() and truth.is_file()):
            scan = make_scan(seed)
            write_points(ply, scan.cloud)
            write_truth(truth, scan.truth)
        truths[name] = truth
    return truths


def bench_quality(work: Path, truths: Dict[str, Path], resources) -> dict:
    out = work / "quality"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_batch([work / "scans"], out, executor=SerialExecutor(),
                    options=RunOptions(progress=False, resources=resources, write_index=True))
    wall = time.perf_counter() - t0
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    per_stage = {s: [] for s in STAGES}
    per_scan = []
    for st in res.statuses:
        per_scan.append(st.seconds)
        for s in st.stages:
            if s.state == "done":
                per_stage.setdefault(s.name, []).append(s.seconds)
    evals = {name: evaluate_item(out / name, read_truth(t)) for name, t in truths.items()}
    objs = [o for e in evals.values() for o in e.objects]
    found = [o for o in objs if o.found]
    fin = lambda xs: [x for x in xs if np.isfinite(x)]  # noqa: E731
    return {
        "n_scans": len(truths), "n_ok": res.n_ok, "wall_s": wall, "peak_rss_mib": peak_mib,
        "per_scan_s": per_scan, "per_stage_s": per_stage,
        "n_truth": len(objs), "n_visible": sum(o.visible for o in objs),
        "n_found_visible": sum(o.found and o.visible for o in objs), "n_found": len(found),
        "n_spurious": sum(e.n_spurious for e in evals.values()),
        "mesh": fin([o.chamfer_mesh_e2 for o in found]), "poisson": fin([o.chamfer_poisson_e2 for o in found]),
        "scan": fin([o.chamfer_scan_e2 for o in found]),
        "pairs": [(o.chamfer_mesh_e2, o.chamfer_poisson_e2) for o in found
                  if np.isfinite(o.chamfer_mesh_e2) and np.isfinite(o.chamfer_poisson_e2)],
        "category_hits": sum(o.category == o.truth_category for o in found),
        "retrieved_category_hits": sum(o.source_category == o.truth_category for o in found),
        "n_flagged": sum(o.match == "no good match" for o in found),
        "pair_flagged": [o.match == "no good match" for o in found
                         if np.isfinite(o.chamfer_mesh_e2) and np.isfinite(o.chamfer_poisson_e2)],  # aligned with pairs
        "failures": {st.item: f"{st.error['stage']}: {st.error['message'][:120]}" for st in res.statuses if not st.ok},
    }


def _items(work: Path, n: int, name: str) -> Path:
    """A folder with ``n`` items: the room scans repeated under new names (hard links where possible)."""
    scans = sorted((work / "scans").glob("*.ply"))
    folder = work / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for i in range(n):
        src = scans[i % len(scans)]
        dst = folder / f"item_{i:03d}.ply"
        try:
            os.link(src, dst)
        except OSError:
            shutil.copyfile(src, dst)
    return folder


def _children_rss() -> int:
    import psutil

    total = 0
    for p in psutil.Process().children(recursive=True):
        try:
            total += p.memory_info().rss
        except psutil.Error:
            continue
    return total


def _sampled_run(inputs: Path, out: Path, executor, resources, period: float = 0.5):
    """Run the batch in a thread and sample the child processes' RSS: (result, wall, [(t, MiB)])."""
    shutil.rmtree(out, ignore_errors=True)
    samples: List[tuple] = []
    box = {}

    def work():
        box["res"] = run_batch([inputs], out, executor=executor, options=RunOptions(progress=False, resources=resources))

    t0 = time.perf_counter()
    th = threading.Thread(target=work)
    th.start()
    while th.is_alive():
        samples.append((time.perf_counter() - t0, _children_rss() / 2**20))
        th.join(period)
    return box["res"], time.perf_counter() - t0, samples


def bench_flatness(work: Path, n: int, resources) -> dict:
    inputs = _items(work, n, "flatness_items")
    res, wall, samples = _sampled_run(inputs, work / "flatness_out", LocalExecutor(workers=2), resources)
    live = [s for s in samples if s[1] > 0]
    q = max(1, len(live) // 4)
    # the first quarter is the warm-up (worker start, model and database loads): compare the second
    # quarter with the last
    first = statistics.mean(m for _, m in live[q:2 * q]) if len(live) >= 2 * q else float("nan")
    last = statistics.mean(m for _, m in live[-q:]) if live else float("nan")
    return {"n_items": n, "n_ok": res.n_ok, "wall_s": wall, "samples": live, "second_quarter_mib": first,
            "last_quarter_mib": last, "max_mib": max((m for _, m in live), default=float("nan"))}


def bench_throughput(work: Path, n: int, resources) -> dict:
    inputs = _items(work, n, "throughput_items")
    out = {}
    for name, ex in (("local", LocalExecutor(workers=2)), ("dask", DaskExecutor(workers=2))):
        res, wall, samples = _sampled_run(inputs, work / f"throughput_{name}", ex, resources)
        out[name] = {"wall_s": wall, "n_ok": res.n_ok, "items_per_min": 60.0 * n / wall,
                     "max_rss_mib": max((m for _, m in samples), default=float("nan"))}
    out["n_items"] = n
    return out


def _fmt_stats(xs) -> str:
    if not xs:
        return "-"
    return f"{np.mean(xs):.3f} (median {np.median(xs):.3f})"


def report(args, quality: dict, flat: dict, thr: dict, load0: float, load1: float, argv=None) -> str:
    q = quality
    lines = header("Pipeline benchmark (scan_to_cad end to end)", script=__file__, argv=argv, libraries=("torch",),
                   preset=f"{'quick' if args.quick else 'full'} (scans {args.scans}, flatness items "
                   f"{args.flatness_items}, throughput items {args.throughput_items})",
                   notes=[f"load average: {load0:.1f} at start, {load1:.1f} at the end. NOTE: 2-core dev machine shared "
                          "with other engineers; absolute times move with their load, ratios are measured side by side "
                          "in one run.",
                          f"model: {args.model or 'bundled default'}; database: {args.db or 'built-in default'}"])
    lines += [
             "## Quality vs ground truth", "",
             f"{q['n_scans']} generated rooms (3 furniture pieces each, 4 views of a 320x240 depth sensor with noise); "
             f"{q['n_ok']}/{q['n_scans']} items ran to the end.", "",
             f"- objects found: **{q['n_found_visible']}/{q['n_visible']} visible** (truth {q['n_truth']}, visible = "
             f">= 200 scan points), {q['n_spurious']} spurious; reported category right for {q['category_hits']}/{q['n_found']} (a 'no good match' object reports 'unknown'; the retrieved source's category is right for {q.get('retrieved_category_hits', 0)}/{q['n_found']}, {q.get('n_flagged', 0)} flagged)",
             "- chamfer ×10⁻² vs the complete truth shape (truth-normalised, 4096 samples a side), mean (median) over "
             f"the {q['n_found']} found objects:",
             "", "| output | chamfer ×10⁻² |", "|---|---:|",
             f"| exported CAD mesh (retrieved + deformed) | {_fmt_stats(q['mesh'])} |",
             f"| Poisson surface of the object's scan points | {_fmt_stats(q['poisson'])} |",
             f"| the scan points themselves | {_fmt_stats(q['scan'])} |", ""]
    if q["pairs"]:
        better = sum(m < p for m, p in q["pairs"])
        lines += [f"Mesh closer to the truth than Poisson for {better}/{len(q['pairs'])} objects.", ""]
    if q["failures"]:
        lines += ["Failed items: " + "; ".join(f"{k}: {v}" for k, v in q["failures"].items()), ""]
    lines += ["## Time (serial, one process)", "",
              f"- wall per scan: mean {np.mean(q['per_scan_s']):.2f} s, median {np.median(q['per_scan_s']):.2f} s "
              f"(whole batch {q['wall_s']:.1f} s incl. model/database load and index.html)",
              f"- peak RSS of the process: {q['peak_rss_mib']:.0f} MiB", "",
              "| stage | mean s | median s | share |", "|---|---:|---:|---:|"]
    total = sum(np.mean(v) for v in q["per_stage_s"].values() if v)
    for s in STAGES:
        v = q["per_stage_s"].get(s) or []
        if v:
            lines.append(f"| {s} | {np.mean(v):.3f} | {np.median(v):.3f} | {np.mean(v) / total:.0%} |")
    lines += ["", "## Memory flatness (2 local workers)", "",
              f"{flat['n_items']} items in {flat['wall_s']:.1f} s ({flat['n_ok']} ok). Workers' total RSS: second quarter "
              f"of the run (after the warm-up quarter) mean {flat['second_quarter_mib']:.0f} MiB, last quarter mean {flat['last_quarter_mib']:.0f} MiB "
              f"(ratio {flat['last_quarter_mib'] / flat['second_quarter_mib']:.2f}), max {flat['max_mib']:.0f} MiB.", "",
              "| t (s) | workers' RSS (MiB) |", "|---:|---:|"]
    step = max(1, len(flat["samples"]) // 12)
    for t, m in flat["samples"][::step]:
        lines.append(f"| {t:.0f} | {m:.0f} |")
    lo, da = thr["local"], thr["dask"]
    lines += ["", "## Throughput: local pool vs Dask LocalCluster (same items, 2 workers each)", "",
              "| executor | wall s | items/min | ok | max workers' RSS MiB |", "|---|---:|---:|---:|---:|",
              f"| LocalExecutor | {lo['wall_s']:.1f} | {lo['items_per_min']:.2f} | {lo['n_ok']}/{thr['n_items']} | {lo['max_rss_mib']:.0f} |",
              f"| DaskExecutor (LocalCluster) | {da['wall_s']:.1f} | {da['items_per_min']:.2f} | {da['n_ok']}/{thr['n_items']} | {da['max_rss_mib']:.0f} |",
              "", f"Dask / local throughput: **{da['items_per_min'] / lo['items_per_min']:.2f}x**.", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--flatness-items", type=int, default=40)
    ap.add_argument("--throughput-items", type=int, default=8)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--db", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.scans, args.flatness_items, args.throughput_items = 2, 4, 2
    resources = {"model": args.model, "database": args.db}
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    load0 = _load()
    print(f"work folder {work}; generating {args.scans} rooms", flush=True)
    truths = make_rooms(work, args.scans)
    print("1/3 quality and time (serial)", flush=True)
    quality = bench_quality(work, truths, resources)
    print(f"   found {quality['n_found_visible']}/{quality['n_visible']}, mesh {_fmt_stats(quality['mesh'])}, "
          f"poisson {_fmt_stats(quality['poisson'])}, {np.mean(quality['per_scan_s']):.2f} s/scan", flush=True)
    print("2/3 memory flatness (2 local workers)", flush=True)
    flat = bench_flatness(work, args.flatness_items, resources)
    print(f"   RSS second quarter {flat['second_quarter_mib']:.0f} MiB, last {flat['last_quarter_mib']:.0f} MiB", flush=True)
    print("3/3 throughput local vs Dask", flush=True)
    thr = bench_throughput(work, args.throughput_items, resources)
    print(f"   local {thr['local']['items_per_min']:.2f}/min, dask {thr['dask']['items_per_min']:.2f}/min", flush=True)
    text = report(args, quality, flat, thr, load0, _load(), None)
    publish(RESULTS, text)
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
