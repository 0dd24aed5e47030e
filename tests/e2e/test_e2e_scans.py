"""End-to-end regression: generated partial scans (three single objects on a floor, two views
each, and one small room) through the built-in scan_to_cad pipeline, scored against the complete
ground-truth shapes.

Figures are chamfer distances ×10⁻² in each truth shape's canonical normalisation (bbox centre,
unit diagonal), 4096 samples a side (:func:`scan2cad_jrd.demo.evaluate_item`). The reference is
the Poisson surface of the object's own scan points (what a user gets without CAD).

Bounds: measured, then set with margin. Measured on this set (DO refinement off, the default); "set" is
over the six found objects (three single, three in the room), compared by the median, which one
misretrieved object cannot swing:

==========================  ===================  =========  ==========================
model                       single objects mesh  room mean  set median: mesh / Poisson
==========================  ===================  =========  ==========================
tiny stand-in (9 sources)   2.59 / 0.24 / 0.58   0.67       0.53 / 0.39
cpu_small, joint step 150   2.50 / 0.12 / 0.31   0.13       0.14 / 0.39
cpu_small, joint step 750   2.51 / 0.10 / 0.88   0.25       0.31 / 0.39
bundled (cpu_small, 1200)   2.47 / 0.09 / 0.14   0.16       0.15 / 0.39
bundled + test-time fit     1.94 / 0.05 / 0.10   0.15       0.10 / 0.39
==========================  ===================  =========  ==========================

(the step 150 and 750 rows are interim checkpoints of the bundled model's training; the last row
is the refine stage's default since the test-time fit, which lowered every one of the six). The chair is
retrieved as a cabinet or table by every model: its thin partial scan fits bulky sources well
one-sidedly. The tiny model is much weaker, so it gets the looser bounds ``TINY``; ``BUNDLED``
applies to the bundled model (or a candidate named by $SCAN2CAD_E2E_MODEL).
"""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.demo import evaluate_item, synthetic_object_scan, synthetic_room_scan
from scan2cad_jrd.io.points import write_points
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.structures import PointCloud

OBJECTS = (("chair", 13), ("table", 11), ("cabinet", 12))
MM_OBJECT = ("table", 11)
ROOM_SEED = 0
TINY = {"per_object": 4.0, "median_vs_poisson": 2.0, "room_mean": 1.5}
BUNDLED = {"per_object": 4.0, "median_vs_poisson": 1.0, "room_mean": 0.6}


@pytest.fixture(scope="module")
def runs(model_files, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    truth = {}
    for cat, seed in OBJECTS:
        scan = synthetic_object_scan(seed, cat)
        write_points(tmp / "inputs" / f"{cat}_{seed}.ply", scan.cloud)
        truth[f"{cat}_{seed}"] = scan.truth
    room = synthetic_room_scan(ROOM_SEED)
    write_points(tmp / "inputs" / "room.ply", room.cloud)
    truth["room"] = room.truth
    # the same table scan in millimetres (scored against the metric one, see test_millimetre_scan...)
    cat, seed = MM_OBJECT
    mm = synthetic_object_scan(seed, cat).cloud
    write_points(tmp / "inputs" / f"{cat}_{seed}_mm.ply", PointCloud(mm.points * 1000.0, colors=mm.colors))
    res = run_batch([tmp / "inputs"], tmp / "out", options=RunOptions(progress=False, resources=model_files.resources()))
    evals = {name: evaluate_item(tmp / "out" / name, t) for name, t in truth.items()}
    bounds = BUNDLED if model_files.bundled else TINY
    return res, evals, bounds, tmp / "out"


def test_every_scan_runs_the_whole_pipeline(runs):
    res, _, _, _ = runs
    assert res.ok, {s.item: s.error for s in res.statuses if not s.ok}
    for st in res.statuses:
        assert [s.name for s in st.stages] == ["read", "denoise", "support", "segment", "canonicalise",
                                               "retrieve_deform", "pose", "refine", "export", "report"]


#: single-object scans the front-end is known to get wrong (asserted last, reported as xfail). Chair
#: seed 13 (a stool the segment stage used to split in two) was here until the segment stage merged
#: pieces lying inside a bigger object's box (segment.merge_enclosed); it is asserted again.
KNOWN_FRONT_END_FAILURES: set = set()


def test_single_objects_within_the_bound(runs):
    _, evals, bounds, _ = runs
    failed = []
    for cat, seed in sorted(OBJECTS, key=lambda cs: cs in KNOWN_FRONT_END_FAILURES):
        ev = evals[f"{cat}_{seed}"]
        (obj,) = ev.objects
        ok = obj.found and ev.n_spurious == 0 and obj.chamfer_mesh_e2 < bounds["per_object"]
        if (cat, seed) in KNOWN_FRONT_END_FAILURES and not ok:
            failed.append((cat, seed, ev.n_spurious, round(obj.chamfer_mesh_e2, 2)))
            continue
        assert obj.found and ev.n_spurious == 0, (cat, ev.to_json())
        assert obj.chamfer_mesh_e2 < bounds["per_object"], (cat, obj)
        assert np.isfinite(obj.chamfer_poisson_e2), (cat, obj)
    if failed:
        pytest.xfail(f"known front-end failures (segmentation splits the object): {failed}")


def test_cad_meshes_beat_the_scans_poisson_surface(runs):
    """Over every found object of the set (single objects and the room's), by the median."""
    _, evals, bounds, _ = runs
    found = [o for ev in evals.values() for o in ev.objects if o.found]
    assert len(found) == len(OBJECTS) + 3
    mesh = np.median([o.chamfer_mesh_e2 for o in found])
    poisson = np.median([o.chamfer_poisson_e2 for o in found])
    assert mesh < bounds["median_vs_poisson"] * poisson, [(o.truth_category, o.chamfer_mesh_e2, o.chamfer_poisson_e2)
                                                           for o in found]


def test_room_objects_found_vs_truth(runs):
    _, evals, bounds, _ = runs
    ev = evals["room"]
    assert ev.n_visible == 3 and ev.n_found_visible == ev.n_visible, ev.to_json()
    assert ev.n_spurious == 0, ev.to_json()
    assert ev.mean("chamfer_mesh_e2") < bounds["room_mean"], ev.to_json()


def test_millimetre_scan_is_exported_in_metres_like_the_metric_one(runs):
    """The table scan in millimetres: result.json says mm came in and metres went out, the mesh has
    the metric scan's size and its fit figures are of the same order (the front-end runs on points
    scaled by 0.001, so the two runs may differ a little, but never by the factor 1000)."""
    import json

    from scan2cad_jrd.io.meshes import read_mesh

    _, _, _, out = runs
    cat, seed = MM_OBJECT
    m = json.loads((out / f"{cat}_{seed}" / "result.json").read_text())
    mm = json.loads((out / f"{cat}_{seed}_mm" / "result.json").read_text())
    assert (mm["units"], mm["input_units"], mm["detected_units"]) == ("m", "mm", "mm")
    assert mm["scale_to_metres"] == pytest.approx(0.001) and m["scale_to_metres"] == 1.0
    assert mm["n_objects"] == m["n_objects"] == 1
    (om,), (omm,) = m["objects"], mm["objects"]
    ext_m = np.ptp(read_mesh(out / f"{cat}_{seed}" / om["files"]["ply"])[0], axis=0)
    ext_mm = np.ptp(read_mesh(out / f"{cat}_{seed}_mm" / omm["files"]["ply"])[0], axis=0)
    # rtol 0.25, not tighter: the two runs see points that differ at float precision, and the
    # test-time fit may settle a near-tie between candidates differently (measured 2026-12-17: an
    # oval table from a quarter-turned start, score 8.4e-4, in metres; a pedestal table, 7.4e-4, in
    # millimetres; extents 0.98 vs 1.15 m along one side). A units error would be a factor 1000.
    np.testing.assert_allclose(np.sort(ext_mm), np.sort(ext_m), rtol=0.25)
    assert omm["fit"]["chamfer_scan_to_mesh"] < 4 * om["fit"]["chamfer_scan_to_mesh"] + 1e-4, (om["fit"], omm["fit"])
    assert omm["fit"]["fscore@5%"] > 0.5 * om["fit"]["fscore@5%"], (om["fit"], omm["fit"])


def test_real_depth_scans(shared_data, model_files, tmp_path):
    """Real PCL depth scans (camera frame, NaN pixels): every item runs, and every exported model
    lies on its object's points: the rms scan→mesh distance is below 15 % of the object's
    bounding-box diagonal (measured: tiny model at most 6.7 %, an interim cpu_small checkpoint
    at most 9.3 %, the bundled model at most 5.6 %)."""
    import json

    scans = [shared_data / "scans" / "pcl" / n for n in ("table_scene_mug_stereo_textured.pcd", "milk_color.pcd")]
    for s in scans:
        if not s.is_file():
            pytest.skip(f"{s} not in the shared data")
    res = run_batch(scans, tmp_path / "out", options=RunOptions(progress=False, resources=model_files.resources()))
    assert res.ok, {s.item: s.error for s in res.statuses if not s.ok}
    for scan in scans:
        doc = json.loads((tmp_path / "out" / scan.stem / "result.json").read_text())
        assert doc["n_objects"] >= 1
        for obj in doc["objects"]:
            diag = obj["scale"][0]  # the canonical frame has unit diagonal: scale = the object's diagonal
            rel = np.sqrt(obj["fit"]["chamfer_scan_to_mesh"]) / diag
            assert rel < 0.15, (scan.name, obj["fit"])
