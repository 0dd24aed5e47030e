"""Benchmark: Scan2CAD's alignment accuracy of the whole scan_to_cad pipeline on generated rooms;
prints the numbers and writes benchmarks/results/alignment.md (atomically).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_alignment.py [--scans 8] [--work DIR]

``--scans`` rooms as ``benchmarks/bench_pipeline.py`` makes them (``scan2cad_jrd.demo.synthetic_room_scan``:
3 pieces of furniture, 4 views of a 320x240 depth sensor with noise, walls). The truth of each room
is written in Scan2CAD's format from the generator's scene (``export.scan2cad_format.truth_annotation``:
each generated source in its database-style canonical frame, placed by its true pose); the pipeline
runs with the bundled model and the default database and writes ``OUT/<room>/scan2cad.json``; the two
are compared with ``export.alignment_accuracy`` (20 cm, 20 degrees modulo the truth's symmetry, 20 %;
a prediction aligns a truth object of the same category — the sources are the database's, not the
room's, so the benchmark's same-CAD rule would count nothing). A room that fails counts its objects
as not aligned.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.demo import synthetic_room_scan  # noqa: E402
from scan2cad_jrd.export.alignment_accuracy import evaluate_alignment, format_report  # noqa: E402
from scan2cad_jrd.export.scan2cad_format import read_scan2cad, scan_annotation, truth_annotation  # noqa: E402
from scan2cad_jrd.io.atomic import write_text_atomic  # noqa: E402
from scan2cad_jrd.io.points import write_points  # noqa: E402
from scan2cad_jrd.pipeline.executors import SerialExecutor  # noqa: E402
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch  # noqa: E402
from scan2cad_jrd.synth import scenes as scn  # noqa: E402

from provenance import header  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "alignment.md"


def room_scene(seed: int):
    """The scene ``synthetic_room_scan(seed)`` scans (the same configuration and seed derivation)."""
    cfg = scn.SceneConfig(n_objects_range=(3, 3), room_size_range=(3.5, 4.5), clutter_probability=0.0)
    rng = np.random.default_rng([int(seed), 1])
    return scn.compose_scene(cfg, int(rng.integers(2**31)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=8)
    ap.add_argument("--work", type=Path, default=None, help="keep the scans and outputs here")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_alignment_"))
    (work / "scans").mkdir(parents=True, exist_ok=True)
    truths = []
    for seed in range(args.scans):
        name = f"room_{seed:03d}"
        scan = synthetic_room_scan(seed)
        scene = room_scene(seed)
        if [t.source_id for t in scan.truth] != [o.source.source_id for o in scene.objects]:
            raise RuntimeError(f"{name}: the recomposed scene is not the scanned one")
        write_points(work / "scans" / f"{name}.ply", scan.cloud)
        truths.append(truth_annotation(name, scene.objects))
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_batch([work / "scans"], out, executor=SerialExecutor(), options=RunOptions(progress=False, write_index=False))
    wall = time.perf_counter() - t0
    predicted = []
    for t in truths:
        f = out / t.id_scan / "scan2cad.json"
        predicted.extend(read_scan2cad(f) if f.is_file() else [scan_annotation(t.id_scan, [])])
    report = evaluate_alignment(predicted, truths)
    matched = [o["error"] for o in report.objects if o["aligned"]]
    closest = [o["error"] for o in report.objects if not o["aligned"] and o["error"] is not None]
    lines = header("Scan2CAD alignment accuracy of the pipeline (generated rooms)", script=__file__, argv=argv,
                   preset=f"{args.scans} rooms, bundled model, default database", libraries=("torch", "open3d"))
    lines += [f"{args.scans} generated rooms, {report.n_total} furniture pieces; {sum(s.ok for s in res.statuses)}/"
              f"{len(res.statuses)} items ran to the end ({wall:.0f} s incl. model and database load). Thresholds "
              "as Scan2CAD's benchmark: 20 cm, 20 deg (modulo the truth's rotational symmetry), 20 % scale; matching "
              "by category.", "",
              f"- **instance accuracy {report.instance_accuracy:.3f}** ({report.n_good}/{report.n_total}), "
              f"class accuracy {report.class_accuracy:.3f}", "",
              "| category (ShapeNet id) | aligned | accuracy |", "|---|---:|---:|"]
    for cat, v in report.per_category.items():
        lines.append(f"| {cat} | {v['n_good']}/{v['n_total']} | {v['accuracy']:.3f} |")
    lines.append("")
    for title, errs in (("aligned objects", matched), ("not aligned, closest prediction of the category", closest)):
        if errs:
            t = np.array([[e["translation"] * 100, e["rotation_deg"], e["scale_percent"]] for e in errs])
            med = np.median(t, axis=0)
            lines.append(f"- {title} ({len(errs)}): median error {med[0]:.1f} cm, {med[1]:.1f} deg, {med[2]:.1f} %")
    missing = sum(1 for o in report.objects if o["error"] is None)
    flips = sum(1 for e in closest if e["translation"] <= 0.2 and e["rotation_deg"] >= 150)
    lines += [f"- of the not aligned: {flips} placed within 20 cm but turned by 150 deg or more (front and back "
              "swapped: the fit figures cannot see this, the alignment accuracy does); "
              f"{missing} with no prediction of their category (missed, or retrieved as another category)", ""]
    text = "\n".join(lines) + "\n"
    print(text)
    print(format_report(report, max_rows=20))
    write_text_atomic(RESULTS, text)


if __name__ == "__main__":
    main()
