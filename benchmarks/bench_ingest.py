"""Benchmark: ingest of single meshes made of many connected components, before vs after the local
proximity search, plus the shared IKEA set and the 300-source default database; prints the numbers
and writes them to benchmarks/results/ingest.md (atomically).

    python benchmarks/bench_ingest.py [--before 7d33bba] [--components 125 250 500 1000]
        [--after-only 2000 4000] [--before-timeout 1200] [--threads 1] [--repeat 3] [--repeat-below 60] [--quick]

"before" is an older revision of the package (default: 7d33bba, the last one that measured every
part against every probe), exported with ``git archive`` into a temporary folder; "after" is this
checkout. Every measurement runs in its own process (benchmarks/ingest_worker.py) after its imports
and a warm-up, before and after side by side, so the ratio compares the same machine state.

* mesh: ``database.prepare.prepare_source`` (segmentation into connected components, small ones
  merged, cap at 16 parts, samples, contacts, projection, symmetry) of
  ``synth.fragmented.fragmented_chair(n, seed=0)``, 32 vertices and 20 faces per component.
  "same result" compares the record's content hash.
* IKEA: ``build_database`` of shared/data/cad/ikea (skipped when absent); default: the procedural
  default database, 100 per category (300 sources). "same result": the database checksums.

A "before" run longer than ``--before-timeout`` is stopped; its time is then extrapolated with a
power law through the measured smaller component counts (marked as such).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.io.atomic import write_text_atomic  # noqa: E402
from scan2cad_jrd.paths import shared_root  # noqa: E402
from scan2cad_jrd.synth.fragmented import fragmented_chair  # noqa: E402
from provenance import machine  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "ingest.md"
WORKER = ROOT / "benchmarks" / "ingest_worker.py"
DEFAULT_BEFORE = "7d33bba"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "n/a"


def _host_line(load_start: str, threads: int) -> str:
    return (f"{machine(('numpy', 'trimesh', 'open3d'))}; runs with {'/'.join(THREAD_VARS)}={threads}; "
            f"load average {load_start} at the start and {_load()} at the end")


def export_revision(rev: str, dest: Path) -> str:
    """Extract the package of git revision ``rev`` into ``dest``; returns its one-line description."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "scan2cad_jrd"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(dest, filter="data")
    return subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%h %s", rev], check=True,
                          capture_output=True, text=True).stdout.strip()


def run_worker(tree: Path, spec: Dict, timeout: Optional[float], cache: Path, threads: int = 1) -> Optional[Dict]:
    """One worker run with ``tree`` first on PYTHONPATH and ``threads`` OpenMP/BLAS threads; None
    when it ran past ``timeout``."""
    env = dict(os.environ, PYTHONPATH=str(tree), SCAN2CAD_CACHE=str(cache), **{k: str(threads) for k in THREAD_VARS})
    try:
        out = subprocess.run([sys.executable, str(WORKER), json.dumps(spec)], env=env, check=True,
                             capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"worker failed for {spec} with {tree}:\n{e.stderr[-3000:]}") from e
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(trees: Dict[str, Path], which: Sequence[str], spec_of, timeout: Optional[float], cache: Path,
            repeat: int, repeat_below: float, threads: int) -> Dict[str, Optional[Dict]]:
    """Run ``spec_of(name)`` with each tree of ``which``, interleaved, ``repeat`` rounds; a run longer
    than ``repeat_below`` s (or stopped at ``timeout``) is not repeated. Returns, per tree, the first
    run's result with the smallest wall and CPU seconds of its runs and the run count (None if stopped)."""
    runs: Dict[str, List[Dict]] = {w: [] for w in which}
    for r in range(repeat):
        for w in which:
            if r > 0 and (not runs[w] or runs[w][0] is None or runs[w][0]["wall_s"] > repeat_below):
                continue
            runs[w].append(run_worker(trees[w], spec_of(w), timeout, cache / w, threads))
    out: Dict[str, Optional[Dict]] = {}
    for w, rs in runs.items():
        if rs[0] is None:
            out[w] = None
            continue
        if len({x["result"] for x in rs}) != 1:
            raise RuntimeError(f"{w}: repeated runs of {spec_of(w)} gave different results")
        out[w] = dict(rs[0], wall_s=min(x["wall_s"] for x in rs), cpu_s=min(x["cpu_s"] for x in rs), runs=len(rs))
    return out


def _extrapolate(ns: List[int], secs: List[float], n: int) -> Optional[float]:
    """Power-law fit ``t = a n^k`` through the measured points, evaluated at ``n``."""
    if len(ns) < 2:
        return None
    k, log_a = np.polyfit(np.log(ns), np.log(secs), 1)
    return float(np.exp(log_a) * n ** k)


def _fmt(r: Optional[Dict], key: str = "wall_s") -> str:
    return "—" if r is None else f"{r[key]:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default=DEFAULT_BEFORE, help="git revision of the 'before' package")
    ap.add_argument("--components", type=int, nargs="+", default=[125, 250, 500, 1000])
    ap.add_argument("--after-only", type=int, nargs="*", default=[2000, 4000])
    ap.add_argument("--before-timeout", type=float, default=1200.0)
    ap.add_argument("--n-per-category", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1,
                    help="OpenMP/BLAS threads of every run (1: on a shared machine, multithreaded BLAS spins and "
                         "the same SVD takes 0.5 to 9 s)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds of each measurement (the fastest is kept)")
    ap.add_argument("--repeat-below", type=float, default=60.0, help="only runs faster than this (s) are repeated")
    ap.add_argument("--quick", action="store_true", help="components 125 250, no after-only, 10 per category")
    args = ap.parse_args(argv)
    if args.quick:
        args.components, args.after_only, args.n_per_category = [125, 250], [], 10
    load_start = _load()
    mesh_rows, set_rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        tmp = Path(tmp)
        before_tree = tmp / "before"
        before_desc = export_revision(args.before, before_tree)
        trees = {"before": before_tree, "after": ROOT}
        measured_before: List[tuple] = []
        for n in sorted(set(args.components) | set(args.after_only)):
            frag = fragmented_chair(n, seed=0)
            npz = tmp / f"fragmented_{n}.npz"
            np.savez(npz, vertices=frag.mesh.vertices, faces=frag.mesh.faces)
            spec = {"case": "mesh", "npz": str(npz)}
            row = {"n": n, "vertices": len(frag.mesh.vertices), "faces": len(frag.mesh.faces), "before": None}
            which = ("after", "before") if n in args.components else ("after",)
            row.update(measure(trees, which, lambda w: spec, args.before_timeout, tmp / "cache", args.repeat,
                               args.repeat_below, args.threads))
            if n in args.components:
                if row["before"] is None:
                    row["extrapolated"] = _extrapolate(*zip(*measured_before), n) if measured_before else None
                else:
                    measured_before.append((n, row["before"]["wall_s"]))
            mesh_rows.append(row)
            print(row, flush=True)
        sets = []
        ikea = shared_root() / "data" / "cad" / "ikea"
        if ikea.is_dir():
            sets.append(("IKEA (shared/data/cad/ikea, 39 GLB)", lambda w: {
                "case": "ikea", "root": str(ikea), "out": str(Path(tempfile.mkdtemp(prefix=f"ikea_{w}_", dir=tmp)) / "ikea.h5")}))
        else:
            print(f"IKEA set not found at {ikea}; skipped")
        sets.append((f"default database (procedural, {3 * args.n_per_category} sources)",  # a fresh cache each run
                     lambda w: {"case": "default", "cache": tempfile.mkdtemp(prefix=f"default_{w}_", dir=tmp),
                                "n_per_category": args.n_per_category}))
        for name, spec_of in sets:
            row = {"set": name}
            row.update(measure(trees, ("after", "before"), spec_of, None, tmp / "cache", args.repeat, args.repeat_below,
                               args.threads))
            set_rows.append(row)
            print(row, flush=True)

    cmd = " ".join(["python", "benchmarks/bench_ingest.py"] + list(argv if argv is not None else sys.argv[1:]))
    lines = [
        "# Ingest benchmark (meshes with many connected components)",
        "",
        f"- machine: {_host_line(load_start, args.threads)}",
        f"- command: `{cmd}`",
        f"- before: `{before_desc}` (every part measured against every probe: one ray-casting scene per part "
        "queried by all probes, dense merge); after: this checkout (one probe index, each part measured only "
        "against the probes near it, sparse merge)",
        f"- each run is a fresh process, timed after its imports and a warm-up; before and after alternate; "
        f"runs shorter than {args.repeat_below:.0f} s are repeated ({args.repeat} rounds) and the fastest wall and "
        "CPU seconds are kept (runs in the table; the machine is shared, so single runs vary by 2x); CPU counts "
        "every thread; speed-up = before / after",
        "",
        "## Single mesh of n box components: `prepare_source` (segment, merge to 16 parts, contacts, projection)",
        "",
        "| components | vertices | faces | before s (wall / cpu) | after s (wall / cpu) | speed-up wall | speed-up cpu | runs | parts | contacts | same record |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in mesh_rows:
        a, b = r["after"], r["before"]
        if b is not None:
            before = f"{b['wall_s']:.2f} / {b['cpu_s']:.2f}"
            up_w, up_c = f"{b['wall_s'] / a['wall_s']:.0f}x", f"{b['cpu_s'] / a['cpu_s']:.0f}x"
            same = "yes" if b["result"] == a["result"] else "**no**"
        elif "extrapolated" in r:
            ex = r["extrapolated"]
            before = f"> {args.before_timeout:.0f} (stopped; ~{ex:.0f} extrapolated)" if ex else f"> {args.before_timeout:.0f} (stopped)"
            up_w = f"~{ex / a['wall_s']:.0f}x" if ex else "—"
            up_c, same = "—", "—"
        else:
            before, up_w, up_c, same = "not run", "—", "—", "—"
        runs = f"{b['runs'] if b else '—'} / {a['runs']}"
        lines.append(f"| {r['n']} | {r['vertices']} | {r['faces']} | {before} | {a['wall_s']:.2f} / {a['cpu_s']:.2f} | "
                     f"{up_w} | {up_c} | {runs} | {a['parts']} | {a['contacts']} | {same} |")
    lines += [
        "",
        "## Database builds",
        "",
        "| set | sources | before s (wall / cpu) | after s (wall / cpu) | speed-up wall | speed-up cpu | runs | parts | contacts | same checksum |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in set_rows:
        a, b = r["after"], r["before"]
        lines.append(f"| {r['set']} | {a['sources']} | {b['wall_s']:.1f} / {b['cpu_s']:.1f} | {a['wall_s']:.1f} / {a['cpu_s']:.1f} | "
                     f"{b['wall_s'] / a['wall_s']:.2f}x | {b['cpu_s'] / a['cpu_s']:.2f}x | {b['runs']} / {a['runs']} | "
                     f"{a['parts']} | {a['contacts']} | "
                     f"{'yes' if a['result'] == b['result'] else '**no**'} |")
    write_text_atomic(RESULTS, "\n".join(lines) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
