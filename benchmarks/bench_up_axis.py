"""Benchmark of the up-axis rule (scan2cad_jrd/io/up_axis.py) on real and generated CAD models;
prints the numbers and writes benchmarks/results/up_axis.md (atomically).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_up_axis.py [--generated 20] [--shared DIR]

Sets, each read in its file's own axes and then also turned to the other convention (so every model
is tried once Z up and once Y up, and the rule must tell which):

* IKEA (``<shared>/data/cad/ikea``, 39 GLBs, truly Z up), Poly Haven (``.../polyhaven``, 6 GLBs, Y
  up), PartNet-Mobility (``.../partnet_mobility``, 38 models, Y up);
* ``--generated`` generated pieces per category (chairs, tables, cabinets), centred on their box so
  the ground cue cannot help (the generator itself builds them standing on z = 0).

Per set: how many models the per-file rule reads upright, by deciding cue; undecided ones fall back
to the format convention, counted here as wrong when it is wrong for that copy (Z-up copies are
scored against the "z" convention, Y-up copies against "y", i.e. the best case for the convention);
and what the collection vote (one axis per folder) gives.
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.database.partnet import read_partnet_model  # noqa: E402
from scan2cad_jrd.io.atomic import write_text_atomic  # noqa: E402
from scan2cad_jrd.io.meshes import merge_parts, read_mesh_parts, up_rotation  # noqa: E402
from scan2cad_jrd.io.up_axis import collection_up_axis, upright_evidence  # noqa: E402
from scan2cad_jrd.paths import shared_root  # noqa: E402
from scan2cad_jrd.synth import furniture  # noqa: E402

from provenance import header  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "up_axis.md"
Y_UP_FROM_Z_UP = up_rotation("y").T


def _sets(shared: Path, n_generated: int):
    """name -> list of (model name, vertices, faces, true axis) in the file's own axes."""
    cad = shared / "data" / "cad"
    out = {}
    if (cad / "ikea").is_dir():
        out["IKEA (Z up)"] = [(f.stem, *merge_parts(read_mesh_parts(f, up_axis="z")), "z")
                              for f in sorted((cad / "ikea").glob("*.glb"))]
    if (cad / "polyhaven").is_dir():
        out["Poly Haven (Y up)"] = [(f.stem, *merge_parts(read_mesh_parts(f, up_axis="z")), "y")
                                    for f in sorted((cad / "polyhaven").glob("*.glb"))]
    if (cad / "partnet_mobility").is_dir():
        out["PartNet-Mobility (Y up)"] = [(d.parent.name + "/" + d.name, *merge_parts(read_partnet_model(d, up_axis="z")), "y")
                                          for d in sorted(p.parent for p in (cad / "partnet_mobility").glob("*/*/result.json"))]
    gen = []
    for s in furniture.generate_many(list(furniture.CATEGORIES), n_generated, 7):
        v, f, _ = s.merged_mesh()
        gen.append((s.source_id, v - (v.min(0) + v.max(0)) / 2, f, "z"))
    out[f"generated, centred ({n_generated} per category, Z up)"] = gen
    return out


def _turned(models):
    """The same models written in the other convention."""
    out = []
    for name, v, f, axis in models:
        if axis == "z":
            out.append((name, v @ Y_UP_FROM_Z_UP.T, f, "y"))
        else:
            out.append((name, v @ Y_UP_FROM_Z_UP, f, "z"))
    return out


def evaluate(models):
    counts = collections.Counter()
    wrong = []
    evidence = {}
    t0 = time.perf_counter()
    for name, v, f, axis in models:
        e = upright_evidence(v, f)
        evidence[name] = e
        picked = e.axis or axis  # undecided: the convention, at best right
        counts[(e.cue, picked == axis)] += 1
        if e.axis is not None and e.axis != axis:
            wrong.append(name)
    seconds = time.perf_counter() - t0
    truth = models[0][3]
    vote, dissent = collection_up_axis(evidence, "y" if truth == "z" else "z")  # the convention against the data
    return counts, wrong, vote == truth, dissent, seconds


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--generated", type=int, default=20, help="generated pieces per category")
    ap.add_argument("--shared", type=Path, default=None, help="the shared folder (default: ../shared)")
    args = ap.parse_args(argv)
    shared = shared_root(args.shared)
    lines = header("Up-axis rule (io/up_axis.py)", script=__file__, argv=argv,
                   preset=f"generated {args.generated} per category", libraries=("open3d", "trimesh", "numpy"))
    lines += ["Each model in its file's axes and turned to the other convention. Per-file rule: upright "
              "reads by the deciding cue (undecided models fall back to the format convention and are counted "
              "right only where that convention is right). Collection vote: one axis for the folder, with the "
              "convention set *against* the truth (as for the IKEA .glb files), so only the geometry can win.", "",
              "| set | copy | models | upright (ground / view / height / convention) | wrong cue | collection vote | "
              "dissenters | ms per model |", "|---|---|---:|---|---:|---|---:|---:|"]
    for name, models in _sets(shared, args.generated).items():
        for copy, ms in (("as stored", models), ("turned", _turned(models))):
            counts, wrong, vote_ok, dissent, seconds = evaluate(ms)
            ok = sum(v for (cue, right), v in counts.items() if right)
            by = " / ".join(str(counts[(c, True)]) for c in ("ground", "view", "height", "none"))
            lines.append(f"| {name} | {copy} ({ms[0][3].upper()} up) | {len(ms)} | {ok} ({by}) | {len(wrong)} | "
                         f"{'right' if vote_ok else 'WRONG'} | {len(dissent)} | {1000 * seconds / len(ms):.0f} |")
            if wrong:
                lines.append(f"|  | wrong: {', '.join(sorted(wrong)[:6])} |  |  |  |  |  |  |")
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(RESULTS, text)


if __name__ == "__main__":
    main()
