"""Benchmark the command line's start-up: `scan2cad --help` (every command module imports the library
at its top, so this is the cost of importing it), wall and CPU time, and where the import time goes.

    python benchmarks/bench_cli_startup.py [--runs 5] [--compare OTHER_CHECKOUT]

``--compare`` measures another checkout (e.g. the tree before a change) in the same run, alternating
the two, so the ratio holds on a shared machine. Writes benchmarks/results/cli_startup.md (atomically).
"""
from __future__ import annotations

import argparse
import collections
import os
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from provenance import header

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.io.atomic import write_text_atomic  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "cli_startup.md"
COMMAND = ["-m", "scan2cad_jrd.cli.main", "--help"]


def _env(checkout: Path, extra: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(checkout), **(extra or {}))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def one_run(checkout: Path) -> Tuple[float, float]:
    """``(wall seconds, CPU seconds user+system)`` of one ``--help`` in a fresh interpreter."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *COMMAND], cwd=checkout, env=_env(checkout), check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def import_breakdown(checkout: Path) -> List[Tuple[str, float]]:
    """Seconds of import time (``-X importtime`` self times) per top-level package, largest first."""
    res = subprocess.run([sys.executable, "-X", "importtime", *COMMAND], cwd=checkout, env=_env(checkout),
                         check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    per: Dict[str, float] = collections.Counter()
    for line in res.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
        if m:
            per[m.group(2).split(".")[0]] += int(m.group(1)) / 1e6
    return sorted(per.items(), key=lambda kv: -kv[1])


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="runs per checkout (median reported)")
    ap.add_argument("--compare", type=Path, default=None, help="another checkout to measure side by side")
    args = ap.parse_args(argv)
    trees = {"this checkout": ROOT}
    if args.compare is not None:
        trees["compared checkout"] = args.compare.resolve()
    for tree in trees.values():  # warm the bytecode caches
        one_run(tree)
    times: Dict[str, List[Tuple[float, float]]] = {k: [] for k in trees}
    for _ in range(args.runs):
        for name, tree in trees.items():
            times[name].append(one_run(tree))
    notes = [f"{name}: `{tree}`" for name, tree in trees.items()]
    lines = header("CLI start-up (`scan2cad --help`)", script=__file__, argv=argv,
                   preset=f"{args.runs} runs per checkout, alternating, after one warm-up run each",
                   libraries=("torch", "scipy", "trimesh", "typer"), notes=notes)
    lines += ["| checkout | wall s (median) | wall s (min) | CPU s user+sys (median) |", "|---|---:|---:|---:|"]
    for name, ts in times.items():
        walls, cpus = [w for w, _ in ts], [c for _, c in ts]
        lines.append(f"| {name} | {statistics.median(walls):.2f} | {min(walls):.2f} | {statistics.median(cpus):.2f} |")
    if len(times) == 2:
        a, b = (statistics.median(c for _, c in ts) for ts in times.values())
        lines += ["", f"CPU time ratio, this / compared: {a / b:.1f}x"]
    lines += ["", "Import time of this checkout's `--help` by top-level package (`-X importtime` self times, one run):",
              "", "| package | s | share |", "|---|---:|---:|"]
    parts = import_breakdown(ROOT)
    total = sum(s for _, s in parts)
    lines += [f"| {k} | {s:.2f} | {100 * s / total:.0f}% |" for k, s in parts[:10]]
    lines += [f"| (all) | {total:.2f} | 100% |", "",
              "CPU time is the steadier figure on a shared machine (wall time waits for the other jobs)."]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(RESULTS, text)
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
