"""Benchmark the procedural furniture generator: shapes/s per category and family, part-count
histogram, and the hand-written primitives against trimesh.creation (side by side, as ratios).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_synth_shapes.py [--per-category 334]
        [--sheet docs/images/furniture_samples.png]

Prints the numbers and writes them to benchmarks/results/synth_shapes.md (atomically).
"""
from __future__ import annotations

import argparse
import collections
import os
import time
from pathlib import Path

import numpy as np
import trimesh

from scan2cad_jrd.io.atomic import write_text_atomic
from scan2cad_jrd.synth.furniture import CATEGORIES, FAMILIES, generate, generate_many
from scan2cad_jrd.synth.furniture import primitives as pr
from scan2cad_jrd.viz.contact_sheet import contact_sheet

from provenance import header

RESULTS = Path(__file__).resolve().parent / "results" / "synth_shapes.md"


def furniture_samples_sheet(path: Path, per_family: int = 2, seed: int = 0, cols: int = 8, tile: int = 224) -> Path:
    """Contact sheet of ``per_family`` shapes (seeds ``seed ..``) of every family of every furniture
    category, captioned ``category/family seed (parts)``; e.g. ``docs/images/furniture_samples.png``."""
    sources = [generate(c, f, seed + k) for c in CATEGORIES for f in FAMILIES[c] for k in range(per_family)]
    labels = [f"{s.category}/{s.meta['family']} {s.meta['seed']} ({s.n_parts} parts)" for s in sources]
    title = f"scan2cad_jrd procedural furniture: {len(sources)} samples, one colour per part"
    return contact_sheet(sources, path, cols=cols, tile=tile, labels=labels, title=title)


def _best_of(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _primitive_rows(n: int = 500):
    cases = [
        ("cylinder, 16 sections", lambda: pr.cylinder((0, 0, 0), 0.3, 0.5, 16), lambda: trimesh.creation.cylinder(0.3, 1.0, sections=16)),
        ("box", lambda: pr.box((0, 0, 0), (0.3, 0.2, 0.1)), lambda: trimesh.creation.box((0.6, 0.4, 0.2))),
        ("uv sphere 16x8", lambda: pr.sphere((0, 0, 0), 0.3, 16, 8), lambda: trimesh.creation.uv_sphere(0.3, count=(8, 16))),
        ("torus 24x10", lambda: pr.torus((0, 0, 0), 0.3, 0.05, 2, 24, 10), lambda: trimesh.creation.torus(0.3, 0.05, major_sections=24, minor_sections=10)),
    ]
    rows = []
    for name, ours, ref in cases:
        t_ours = _best_of(lambda: [ours() for _ in range(n)]) / n
        t_ref = _best_of(lambda: [ref() for _ in range(n)]) / n
        rows.append((name, t_ours * 1e6, t_ref * 1e6, t_ref / t_ours))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=334, help="shapes per category (default 334, about 1,000 in all)")
    ap.add_argument("--per-family", type=int, default=40, help="shapes per family for the per-family table")
    ap.add_argument("--sheet", type=Path, default=None, help="also write the family contact sheet PNG here")
    args = ap.parse_args()

    n = args.per_category
    load = os.getloadavg()[0]
    generate_many(CATEGORIES, 2, 10_000_000)  # warm-up: imports, first calls

    cat_rows, all_sources, total_t = [], [], 0.0
    for c in CATEGORIES:
        t = time.perf_counter()
        srcs = generate_many([c], n, 0)
        dt = time.perf_counter() - t
        total_t += dt
        all_sources += srcs
        cat_rows.append((c, n, dt, n / dt, np.mean([s.n_parts for s in srcs]),
                         np.mean([sum(len(p.vertices) for p in s.parts) for s in srcs])))

    fam_rows = []
    for c in CATEGORIES:
        for f in FAMILIES[c]:
            t = time.perf_counter()
            srcs = [generate(c, f, s) for s in range(args.per_family)]
            dt = time.perf_counter() - t
            counts = [s.n_parts for s in srcs]
            fam_rows.append((c, f, args.per_family / dt, min(counts), max(counts),
                             sum(s.symmetry_plane is not None for s in srcs) / len(srcs)))

    hist = collections.Counter(s.n_parts for s in all_sources)
    prim = _primitive_rows()

    lines = header("Procedural furniture generator", script=__file__, libraries=("numpy", "trimesh"),
                   preset=f"{n} shapes per category via `generate_many(category, {n}, seed=0)`; {args.per_family} "
                   "seeds per family",
                   notes=[f"threads: the generator is single-threaded numpy; 1-minute load average at start {load:.2f}"])
    lines += [
        f"**{len(all_sources)} shapes in {total_t:.2f} s = {len(all_sources) / total_t:.0f} shapes/s** (one core)",
        "",
        "| category | shapes | seconds | shapes/s | mean parts | mean vertices |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    lines += [f"| {c} | {k} | {dt:.2f} | {r:.0f} | {mp:.1f} | {mv:.0f} |" for c, k, dt, r, mp, mv in cat_rows]
    lines += ["", "| category | family | shapes/s | parts min | parts max | symmetric share |", "|---|---|---:|---:|---:|---:|"]
    lines += [f"| {c} | {f} | {r:.0f} | {lo} | {hi} | {s:.2f} |" for c, f, r, lo, hi, s in fam_rows]
    lines += ["", f"Part-count histogram over the {len(all_sources)} shapes (parts: shapes):", ""]
    lines += ["    " + ", ".join(f"{k}: {hist[k]}" for k in sorted(hist))]
    lines += ["", "Primitives, microseconds per call (best of 3 x 500), ours vs `trimesh.creation`:", "",
              "| primitive | ours (us) | trimesh (us) | trimesh / ours |", "|---|---:|---:|---:|"]
    lines += [f"| {name} | {a:.0f} | {b:.0f} | {r:.2f} |" for name, a, b, r in prim]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(RESULTS, text)
    print(f"wrote {RESULTS}")
    if args.sheet is not None:
        furniture_samples_sheet(args.sheet)
        print(f"wrote {args.sheet}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
