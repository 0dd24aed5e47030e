"""Front-end stages (denoise, support, segment, canonicalise) and stage ``instances`` in real batches:
objects vs the truth of a generated room, millimetre scans, a tilted scan, a floor-only scan that
fails alone, pre-segmented inputs, the pipeline files' settings, and process_scan (the same chain in
memory) finding what the stages found."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.demo import synthetic_room_scan
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend import FrontendConfig, process_scan
from scan2cad_jrd.io.points import write_points
from scan2cad_jrd.pipeline import default_registry, load_pipeline
from scan2cad_jrd.pipeline.artifacts import read_cloud, read_objects
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.pipeline.stages.frontend import read_frame
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.pipeline import write_pipeline
from scan2cad_jrd.testing.voxel_meshes import box_union_mesh

FRONT = ["read", "denoise", "support", "segment", "canonicalise"]
QUIET = RunOptions(progress=False)


def _rigid(seed: int, tilt_deg: float) -> np.ndarray:
    """A rotation tilting Z by ``tilt_deg`` about a random horizontal axis, a random yaw, a shift."""
    rng = np.random.default_rng(seed)
    axis = np.r_[rng.normal(size=2), 0.0]
    axis /= np.linalg.norm(axis)
    t = np.radians(tilt_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    tilt = np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k
    yaw = rng.uniform(-np.pi, np.pi)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = tilt @ rz
    m[:3, 3] = rng.uniform(-3, 3, 3)
    return m


def _objects(out: Path, item: str, stage: str):
    d = out / item
    return d, read_objects(d / "work" / stage / "objects.json")


def _dominant_share(item_dir: Path, entry) -> tuple:
    lab = read_cloud(item_dir / entry.points).attributes["instance"]
    ids, counts = np.unique(lab, return_counts=True)
    return int(ids[np.argmax(counts)]), float(counts.max() / counts.sum())


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("frontend_stages")
    scans = tmp / "scans"
    room = synthetic_room_scan(0, keep_labels=True)
    write_points(scans / "room.ply", room.cloud)
    mm = PointCloud(room.cloud.points * 1000.0, attributes=dict(room.cloud.attributes))
    write_points(scans / "room_mm.ply", mm)
    m = _rigid(5, 20.0)
    write_points(scans / "room_tilted.ply", room.cloud.transformed(m))
    rng = np.random.default_rng(3)
    floor = np.c_[rng.uniform(0, 4, (30000, 2)), rng.normal(0, 0.003, 30000)]
    write_points(scans / "floor_only.ply", PointCloud(floor))
    pipe = write_pipeline(tmp / "front.toml", FRONT)
    res = run_batch([scans], tmp / "out", pipeline=pipe, options=QUIET)
    return tmp / "out", res, room, m


def test_room_objects_match_the_truth(batch):
    out, res, room, _ = batch
    st = {s.item: s for s in res.statuses}
    assert st["room"].ok, st["room"].error
    item_dir, entries = _objects(out, "room", "05_canonicalise")
    visible = sorted(t.instance for t in room.truth if t.n_scan_points >= 200)
    found = sorted(_dominant_share(item_dir, e)[0] for e in entries)
    assert found == visible
    assert all(_dominant_share(item_dir, e)[1] > 0.9 for e in entries)
    frame = read_frame(item_dir / "work" / "03_support" / "frame.json")
    g = frame.gravity_from_input
    # the generated room is Z-up with its floor at z = 0: gravity is a turn about Z (walls aligned)
    assert abs(g[2, 2] - 1.0) < 1e-3 and abs(g[2, 3]) < 0.02
    np.testing.assert_allclose(frame.metric_from_input, np.eye(4))
    for e in entries:
        pts = read_cloud(item_dir / e.points).points
        canon = (pts - e.world_from_object[:3, 3]) @ np.linalg.inv(e.world_from_object[:3, :3]).T
        lo, hi = canon.min(0), canon.max(0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-9)
    # every piece of furniture stands on the floor (z = 0 here) and kept its feet: its bottom is at it
    for e in entries:
        # the gap is what the floor removal left under each object (the column rule,
        # SupportConfig.keep_columns, keeps band points under legs)
        assert e.support_kind == "floor" and abs(e.support_z) < 0.01 and -0.01 < e.support_gap < 0.04, e
    summary = {s.name: s.summary for s in st["room"].stages}
    assert summary["denoise"]["counts"]["input"] == len(room.cloud)
    assert summary["segment"]["n_objects"] == len(entries) and summary["support"]["support_kind"] == "floor"


def test_millimetre_scan_is_detected_and_outputs_stay_in_file_units(batch):
    out, res, _, _ = batch
    st = {s.item: s for s in res.statuses}["room_mm"]
    assert st.ok, st.error
    den = next(s.summary for s in st.stages if s.name == "denoise")
    assert den["detected_unit"] == "mm" and den["units_scale"] == pytest.approx(0.001)
    item_mm, mm = _objects(out, "room_mm", "05_canonicalise")
    item_m, m = _objects(out, "room", "05_canonicalise")
    assert len(mm) == len(m)
    for a, b in zip(sorted(mm, key=lambda e: e.instance), sorted(m, key=lambda e: e.instance)):
        scale_mm = np.cbrt(np.linalg.det(a.world_from_object[:3, :3]))
        scale_m = np.cbrt(np.linalg.det(b.world_from_object[:3, :3]))
        assert scale_mm == pytest.approx(1000 * scale_m, rel=0.05)  # same object, file units kept
        assert read_cloud(item_mm / a.points).points.max() > 100


def test_tilted_scan_gets_gravity_back(batch):
    out, res, room, m = batch
    st = {s.item: s for s in res.statuses}["room_tilted"]
    assert st.ok, st.error
    item_dir, entries = _objects(out, "room_tilted", "05_canonicalise")
    g = read_frame(item_dir / "work" / "03_support" / "frame.json").gravity_from_input
    up_in_input = m[:3, :3] @ [0, 0, 1.0]
    assert np.degrees(np.arccos(np.clip(g[2, :3] @ up_in_input, -1, 1))) < 1.0
    for e in entries:  # canonical Z is the true up
        r = e.world_from_object[:3, :3]
        z_world = r @ [0, 0, 1.0]
        assert np.degrees(np.arccos(np.clip(z_world @ up_in_input / np.linalg.norm(z_world), -1, 1))) < 1.0
    visible = sum(t.n_scan_points >= 200 for t in room.truth)
    assert len(entries) == visible
    assert all(e.support_kind == "floor" and abs(e.support_z) < 0.01 and abs(e.support_gap) < 0.04 for e in entries)


def test_floor_only_scan_fails_alone(batch):
    out, res, _, _ = batch
    st = {s.item: s for s in res.statuses}
    assert not st["floor_only"].ok and st["room"].ok
    err = st["floor_only"].error
    assert err["type"] == "StageError" and "no object found" in err["message"]
    assert err["stage"] in ("support", "segment")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_failed"] == 1


def _objects_folder(root: Path) -> Path:
    folder = root / "kitchen_objects"
    rng = np.random.default_rng(0)
    box = rng.uniform([0, 0, 0], [0.5, 0.4, 0.8], (500, 3)) + [2, 1, 0]
    ball = rng.normal(size=(400, 3))
    ball = 0.3 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + [-1, 0, 0.3]
    write_points(folder / "a_box.ply", PointCloud(box))
    write_points(folder / "b_ball.ply", PointCloud(ball))
    write_points(folder / "c_speck.ply", PointCloud(rng.normal(size=(5, 3))))
    (folder / "objects.json").write_text(json.dumps({"objects": [{"file": "a_box.ply", "category": "cabinet"}]}))
    return folder


def test_presegmented_inputs(tmp_path):
    folder = _objects_folder(tmp_path)
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(0, 1, (300, 3)), rng.uniform(3, 4, (200, 3)), rng.uniform(6, 7, (50, 3)),
                          rng.uniform(-5, 5, (40, 3))])
    labels = np.r_[np.full(300, 7), np.full(200, 2), np.full(50, 4), np.full(40, -1)]
    labelled = write_points(tmp_path / "labelled.ply", PointCloud(pts, attributes={"instance": labels}))
    write_points(tmp_path / "unlabelled.ply", PointCloud(pts))
    pipe = write_pipeline(tmp_path / "seg.toml", ["read", "instances", "canonicalise"],
                          {"instances": {"min_points": 60}}, accepts=("objects", "scan"))
    res = run_batch([folder, labelled, tmp_path / "unlabelled.ply"], tmp_path / "out", pipeline=pipe, options=QUIET)
    st = {s.item: s for s in res.statuses}
    assert st["kitchen_objects"].ok and st["labelled"].ok
    item_dir, entries = _objects(tmp_path / "out", "kitchen_objects", "03_canonicalise")
    assert [(e.instance, e.category) for e in entries] == [(0, "cabinet"), (1, None)]  # the 5-point speck dropped
    assert all(e.support_kind is None and e.support_z is None for e in entries)  # no support stage ran
    inst = next(s.summary for s in st["kitchen_objects"].stages if s.name == "instances")
    assert inst["n_objects"] == 2 and any("dropped" in w for w in inst["warnings"])
    box = read_cloud(item_dir / entries[0].points).points
    lo, hi = box.min(0), box.max(0)
    np.testing.assert_allclose(entries[0].world_from_object[:3, 3], (lo + hi) / 2, atol=1e-9)
    item_dir, entries = _objects(tmp_path / "out", "labelled", "03_canonicalise")
    assert sorted(e.instance for e in entries) == [2, 7]  # label 4 has 50 < 60 points, -1 is unlabelled
    for e in entries:
        assert set(read_cloud(item_dir / e.points).attributes["instance"].tolist()) == {e.instance}
    err = st["unlabelled"].error
    assert err["type"] == "InputError" and "unlabelled.ply" in err["message"] and "'instance'" in err["message"]


def test_segment_can_use_given_labels(tmp_path):
    room = synthetic_room_scan(0, keep_labels=True)
    write_points(tmp_path / "scans" / "room.ply", room.cloud)
    pipe = write_pipeline(tmp_path / "p.toml", ["read", "segment", "canonicalise"],
                          {"segment": {"instance_attribute": "instance", "cluster": {"min_cluster_points": 100}}})
    res = run_batch([tmp_path / "scans"], tmp_path / "out", pipeline=pipe, options=QUIET)
    assert res.ok, res.statuses[0].error
    _, entries = _objects(tmp_path / "out", "room", "03_canonicalise")
    want = sorted(t.instance for t in room.truth if t.n_scan_points >= 100)
    assert sorted(e.instance for e in entries) == want
    seg = next(s.summary for s in res.statuses[0].stages if s.name == "segment")
    assert seg["method"] == "attribute:instance"
    assert any("no support stage" in w for w in seg["warnings"])


def test_builtin_pipelines_resolve_and_settings_are_strict(tmp_path):
    reg = default_registry()
    assert {"denoise", "support", "segment", "canonicalise", "instances"} <= set(reg.names())
    scan = load_pipeline("scan_to_cad", reg)
    assert [s.name for s in scan.stages][:5] == FRONT
    assert load_pipeline("segmented_objects_to_cad", reg).accepts == ("objects", "scan")
    good = write_pipeline(tmp_path / "good.toml", FRONT, {"denoise": {"units": {"units": "mm"}, "filter": {"voxel_size": 0.02}},
                                                          "support": {"detect": {"up_hint": "+z"}, "margin": 0.03}})
    p = load_pipeline(good, reg)
    cfg = {s.name: s.config for s in p.stages}
    assert cfg["denoise"].units.units == "mm" and cfg["denoise"].filter.voxel_size == 0.02
    assert cfg["denoise"].filter.statistical_nb_neighbors == 20  # the rest: defaults
    assert cfg["support"].margin == 0.03 and cfg["support"].detect.up_hint == "+z"
    assert cfg["support"].detect.distance_threshold == 0.02
    for bad, match in (({"denoise": {"bogus": 1}}, "unknown key 'stages.denoise.bogus'"),
                       ({"denoise": {"filter": {"bogus": 1}}}, "unknown key 'stages.denoise.filter.bogus'"),
                       ({"denoise": {"voxel_size": 0.02}}, "unknown key 'stages.denoise.voxel_size'"),
                       ({"denoise": {"units": {"units": "km"}}}, "units"),
                       ({"segment": {"cluster": {"eps": -1.0}}}, "eps"),
                       ({"canonicalise": {"min_points": 1}}, "min_points")):
        path = write_pipeline(tmp_path / "bad.toml", FRONT, bad)
        with pytest.raises(InputError, match=match) as e:
            load_pipeline(path, reg)
        assert "bad.toml" in str(e.value)


@pytest.mark.parametrize("item", ["room", "room_mm", "room_tilted"])
def test_process_scan_gives_what_the_stages_give(batch, item):
    """One chain: process_scan on the read stage's cloud finds the objects the stages found, in the
    same canonical frames, to the last bit (metres, millimetres, a tilted frame)."""
    out, _, _, _ = batch
    cloud = read_cloud(next((out / item).glob("work/01_read/cloud.npz")))
    res = process_scan(cloud, FrontendConfig())
    item_dir, entries = _objects(out, item, "05_canonicalise")
    assert len(res.objects) == len(entries)
    by_points = {tuple(np.round(read_cloud(item_dir / e.points).points.mean(0), 6)): e for e in entries}
    for obj in res.objects:
        pts = cloud.points[obj.instance_index]
        e = by_points[tuple(np.round(pts.mean(0), 6))]
        np.testing.assert_array_equal(pts, read_cloud(item_dir / e.points).points)
        np.testing.assert_array_equal(obj.world_from_canonical, e.world_from_object)
    frame = read_frame(item_dir / "work" / "03_support" / "frame.json")
    np.testing.assert_array_equal(res.frame.gravity_from_input, frame.gravity_from_input)


def test_segment_stage_falls_back_to_the_mesh_for_an_oversized_cluster(tmp_path):
    # two 0.8 m boxes touching through a thin bridge (one 1.8 m DBSCAN cluster, over max_size 1.5 m)
    # and a separate box, written as a PLY mesh: the stage reads its faces and segments the cluster
    v, f = box_union_mesh([((0.5, 0.5, 0.0), (1.3, 1.1, 0.8)), ((1.5, 0.5, 0.0), (2.3, 1.1, 0.8)),
                           ((1.3, 0.75, 0.4), (1.5, 0.85, 0.45)), ((0.5, 2.0, 0.0), (1.0, 2.4, 0.5))], 0.05)
    (tmp_path / "scans").mkdir()
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "scans" / "room.ply")
    counts = {}
    for on in (False, True):
        pipe = write_pipeline(tmp_path / f"p{on}.toml", ["read", "segment"],
                              {"segment": {"oversize_mesh_fallback": on, "cluster": {"max_size": 1.5}}})
        res = run_batch([tmp_path / "scans"], tmp_path / f"out{on}", pipeline=pipe, options=QUIET)
        assert res.ok, res.statuses[0].error
        seg = next(s.summary for s in res.statuses[0].stages if s.name == "segment")
        counts[on] = (seg["method"], seg["n_objects"])
    assert counts == {False: ("dbscan", 1), True: ("dbscan+mesh", 3)}
