"""Benchmark: source database build times (default generator database, the shared IKEA set) and
read times; prints the numbers and writes them to benchmarks/results/database.md (atomically).

    .venv/bin/python benchmarks/bench_database.py [--n-per-category 100] [--quick]

--quick builds 10 per category (for a smoke run); the IKEA set is skipped when shared/ is absent.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path


from scan2cad_jrd.database.build import build_database
from scan2cad_jrd.database.default import default_database
from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.report import summarize
from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.io.atomic import write_text_atomic
from scan2cad_jrd.paths import shared_root

from provenance import header

RESULTS = Path(__file__).resolve().parent / "results" / "database.md"


def _reads(db: SourceDatabase) -> dict:
    t = time.perf_counter()
    fresh = SourceDatabase.open(db.path)
    t_open = time.perf_counter() - t
    t = time.perf_counter()
    samples = fresh.all_samples()
    t_all = time.perf_counter() - t
    t = time.perf_counter()
    fresh.batch(list(range(min(64, len(fresh)))))
    t_batch = time.perf_counter() - t
    t = time.perf_counter()
    for i in range(min(20, len(fresh))):
        fresh.get(i)
    t_get = (time.perf_counter() - t) / min(20, len(fresh))
    return {"open_ms": 1e3 * t_open, "all_samples_s": t_all, "all_samples_shape": tuple(samples.shape),
            "batch64_ms": 1e3 * t_batch, "get_ms": 1e3 * t_get, "size_mb": db.path.stat().st_size / 2**20}


def _row(name: str, seconds: float, db: SourceDatabase, reads: dict) -> dict:
    s = summarize(db)
    return {
        "set": name, "sources": s["n_sources"], "build_s": seconds, "ms_per_source": 1e3 * seconds / max(1, len(db)),
        "mean_parts": s["parts"]["mean"], "mean_contacts": s["contacts"]["mean"],
        "symmetric": s["symmetric_fraction"], **reads,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-per-category", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="10 per category")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    n = 10 if args.quick else args.n_per_category
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_db_") as tmp:
        t = time.perf_counter()
        db = default_database(Path(tmp) / "cache", n_per_category=n, seed=0)
        rows.append(_row(f"default (generator, {n} x chair/table/cabinet)", time.perf_counter() - t, db, _reads(db)))
        print(rows[-1])
        ikea = shared_root() / "data" / "cad" / "ikea"
        if ikea.is_dir():
            t = time.perf_counter()
            res = build_database(ikea, Path(tmp) / "ikea.h5", config=IngestConfig(up_axis="z"))
            rows.append(_row("IKEA (shared/data/cad/ikea, GLB)", time.perf_counter() - t, res.database, _reads(res.database)))
            print(rows[-1])
        else:
            print(f"IKEA set not found at {ikea}; skipped")
    lines = header(
        "Source database benchmark", script=__file__, argv=argv, libraries=("torch",),
        preset=f"IngestConfig() defaults (2048 samples, max 16 parts, contact tol 0.01 diag), n_per_category={n}",
        notes=["build = discover + generate/read + segment/merge + samples + contacts + projection + symmetry + HDF5 "
               "write, one process"])
    lines += [
        "| set | sources | build s | ms/source | mean parts | mean contacts | symmetric | file MB | open ms | all_samples s | batch(64) ms | get ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['set']} | {r['sources']} | {r['build_s']:.1f} | {r['ms_per_source']:.0f} | {r['mean_parts']:.1f} | "
            f"{r['mean_contacts']:.1f} | {100 * r['symmetric']:.0f}% | {r['size_mb']:.1f} | {r['open_ms']:.1f} | "
            f"{r['all_samples_s']:.2f} | {r['batch64_ms']:.0f} | {r['get_ms']:.1f} |"
        )
    write_text_atomic(RESULTS, "\n".join(lines) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
