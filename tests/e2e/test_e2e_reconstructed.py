"""Regression on generated reconstructed-mesh rooms: TSDF-fused scans (holes under and behind
objects, merged contacts, a warped floor; :mod:`scan2cad_jrd.synth.reconstructed`) through the
built-in scan_to_cad pipeline, scored against the complete ground-truth shapes
(:func:`scan2cad_jrd.demo.evaluate_item`).

A lighter reconstruction than the benchmark's (``benchmarks/bench_reconstructed.py``: 40 frames of
240x180, 2 cm voxels) to stay within a minute on 2 cores: 20 frames of 160x120, 2.5 cm voxels.

Bounds: measured on these rooms with the bundled model, then set below with margin. Measured
(2026-12-17, after the remnant rules, the wall rule as the floor's and the recalibrated
confidence): found 6/6 visible, category right 4/6 (room 2's cabinet comes out "unknown" from a
sofa source, chamfer 5.8 ×10⁻², and one chair "unknown"; 1 spurious there; before those changes 2/6
with 2 spurious), mesh better than Poisson 3/6. These are far below the issue's goals (category >= 90 %, better >= 80 %): the bounds guard
against regressions, they do not certify the goals. The tiny stand-in model gets looser ones.
"""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.demo import evaluate_item, synthetic_reconstructed_room_scan
from scan2cad_jrd.io.points import write_points
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.synth.reconstructed import ReconstructionConfig

SEEDS = (0, 2)
CONFIG = ReconstructionConfig(n_frames=20, width=160, height=120, voxel_length=0.025, sdf_trunc=0.075)
#: found share of the visible objects, category right share of the found, mesh-better-than-Poisson share
BUNDLED = {"found": 0.8, "category": 0.5, "better": 0.3}
TINY = {"found": 0.8, "category": 0.0, "better": 0.0}


@pytest.fixture(scope="module")
def evaluations(model_files, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reconstructed")
    truth = {}
    for seed in SEEDS:
        scan = synthetic_reconstructed_room_scan(seed, config=CONFIG)
        write_points(tmp / "inputs" / f"room_{seed}.ply", scan.cloud)
        truth[f"room_{seed}"] = scan.truth
    res = run_batch([tmp / "inputs"], tmp / "out", options=RunOptions(progress=False, resources=model_files.resources()))
    evals = {name: evaluate_item(tmp / "out" / name, t) for name, t in truth.items()}
    return res, evals, BUNDLED if model_files.bundled else TINY


def test_reconstructed_rooms_run_to_the_end(evaluations):
    res, _, _ = evaluations
    assert res.ok, {s.item: s.error for s in res.statuses if not s.ok}


def test_objects_found_category_and_better_than_poisson(evaluations):
    _, evals, bounds = evaluations
    objs = [o for ev in evals.values() for o in ev.objects]
    visible = [o for o in objs if o.visible]
    found = [o for o in objs if o.found]
    pairs = [(o.chamfer_mesh_e2, o.chamfer_poisson_e2) for o in found
             if np.isfinite(o.chamfer_mesh_e2) and np.isfinite(o.chamfer_poisson_e2)]
    detail = {k: ev.to_json() for k, ev in evals.items()}
    assert len(visible) >= 5, detail
    assert sum(o.found for o in visible) >= bounds["found"] * len(visible), detail
    assert sum(o.category == o.truth_category for o in found) >= bounds["category"] * len(found), detail
    assert pairs and sum(m < p for m, p in pairs) >= bounds["better"] * len(pairs), detail


def test_reported_category_follows_the_verdict(evaluations):
    """A found object reports its retrieved source's category when its fit is "ok" and "unknown" when
    it is "no good match"; the evaluation keeps the retrieved category either way."""
    _, evals, _ = evaluations
    found = [o for ev in evals.values() for o in ev.objects if o.found]
    assert found
    for o in found:
        assert o.match in ("ok", "no good match", "unchecked") and o.source_category, o
        assert o.category == (o.source_category if o.match != "no good match" else "unknown"), o
