"""One timed ingest run for benchmarks/bench_ingest.py, in its own process, against whichever
``scan2cad_jrd`` is first on PYTHONPATH (the current tree, or an older revision exported by the
benchmark). It only uses API that both have, and prints one JSON line.

    python benchmarks/ingest_worker.py '{"case": "mesh", "npz": "m.npz"}'
    python benchmarks/ingest_worker.py '{"case": "ikea", "root": ".../cad/ikea", "out": "ikea.h5"}'
    python benchmarks/ingest_worker.py '{"case": "default", "cache": "cache_dir", "n_per_category": 100}'
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from scan2cad_jrd.database.build import build_database
from scan2cad_jrd.database.default import default_database
from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.prepare import prepare_source
from scan2cad_jrd.database.report import summarize
from scan2cad_jrd.database.store import content_hash, record_arrays, record_attrs
from scan2cad_jrd.structures.cad_source import PartMesh


def _two_boxes() -> PartMesh:
    """A small single mesh of two touching boxes (to load every lazily imported library first)."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    v = np.concatenate([signs * 0.5, signs * [0.2, 0.2, 0.5] + [0.0, 0.0, 1.0]])
    return PartMesh(v, np.concatenate([faces, faces + 8]), "warmup")


def _timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def main(spec: dict) -> dict:
    case = spec["case"]
    if case == "mesh":
        prepare_source([_two_boxes()], source_id="warmup")
        with np.load(spec["npz"], allow_pickle=False) as z:
            mesh = PartMesh(z["vertices"], z["faces"], "fragmented", "part")
        rec, wall, cpu = _timed(lambda: prepare_source([mesh], source_id="fragmented", category="chair"))
        return {"wall_s": wall, "cpu_s": cpu, "parts": rec.source.n_parts, "contacts": len(rec.source.contacts),
                "result": content_hash(record_arrays(rec), record_attrs(rec))}
    if case == "ikea":
        res, wall, cpu = _timed(lambda: build_database(Path(spec["root"]), Path(spec["out"]),
                                                       config=IngestConfig(up_axis="z")))
        db = res.database
    elif case == "default":
        db, wall, cpu = _timed(lambda: default_database(Path(spec["cache"]), n_per_category=spec["n_per_category"]))
    else:
        raise ValueError(f"unknown case {case!r}")
    s = summarize(db)
    return {"wall_s": wall, "cpu_s": cpu, "sources": s["n_sources"], "parts": s["parts"]["total"],
            "contacts": s["contacts"]["total"], "result": db.checksum}


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
