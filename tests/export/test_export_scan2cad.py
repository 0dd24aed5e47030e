"""Scan2CAD's annotation format (trs, bbox, center, sym, ids) and its alignment accuracy: known
answers, the round trip on a generated room with known truth, perturbations that must fail, the CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from scan2cad_jrd.cli.main import main
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.export.alignment_accuracy import (AlignmentConfig, evaluate_alignment, evaluate_alignment_files,
                                                    rotation_error_deg)
from scan2cad_jrd.export.meshes import deform_source_parts
from scan2cad_jrd.export.results import compose_similarity
from scan2cad_jrd.export.scan2cad_format import (SYM_NONE, SYM_UP_2, SYM_UP_4, SYM_UP_INF, WORLD_FROM_SCAN,
                                                 AlignedModel, ScanAnnotation, Trs, cad_box, cad_file_name,
                                                 canonical_source, object_aligned_model, read_scan2cad,
                                                 rotational_symmetry, scan_annotation, truth_annotation,
                                                 write_cad_models, write_scan2cad)
from scan2cad_jrd.io.meshes import read_mesh_parts
from scan2cad_jrd.structures import CADSource, PartMesh
from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part


def _src(parts, sid="s", cat="table"):
    return canonical_source(CADSource(sid, parts, category=cat))[0]


def _moved(model: AlignedModel, scan_from_scan: np.ndarray) -> AlignedModel:
    """``model`` moved by a transform applied in the scan frame."""
    q = np.eye(4)
    q[:3, :3] = WORLD_FROM_SCAN
    m = q @ scan_from_scan @ q.T @ model.trs.matrix
    return AlignedModel(model.id_cad, model.catid_cad, model.sym, Trs.from_matrix(m), model.bbox, model.center)


@pytest.fixture(scope="module")
def room():
    scene = compose_scene(SceneConfig(n_objects_range=(4, 5), clutter_probability=0.0), seed=3)
    return scene, truth_annotation("room_3", scene.objects)


def test_format_keys_and_frames_follow_scan2cad(tmp_path, room):
    scene, truth = room
    path = write_scan2cad(tmp_path / "s.json", [truth])
    (doc,) = json.loads(path.read_text())
    assert set(doc) == {"id_scan", "trs", "n_aligned_models", "aligned_models"}
    assert doc["n_aligned_models"] == len(scene.objects) == len(doc["aligned_models"])
    # the scan's trs: -90 degrees about X (Z up -> Y up), as ScanNet scans carry in Scan2CAD
    np.testing.assert_allclose(doc["trs"]["rotation"], [np.sqrt(0.5), -np.sqrt(0.5), 0, 0], atol=1e-12)
    assert doc["trs"]["translation"] == [0.0, 0.0, 0.0] and doc["trs"]["scale"] == [1.0, 1.0, 1.0]
    for m, o in zip(doc["aligned_models"], scene.objects):
        assert set(m) == {"trs", "bbox", "center", "sym", "id_cad", "catid_cad"}
        assert set(m["trs"]) == {"translation", "rotation", "scale"}
        assert m["id_cad"] == o.source.source_id
        assert m["catid_cad"] == {"chair": "03001627", "table": "04379243", "cabinet": "02933112"}[o.category]
        assert m["sym"] in (SYM_NONE, SYM_UP_2, SYM_UP_4, SYM_UP_INF)
        assert np.linalg.norm(2 * np.asarray(m["bbox"])) == pytest.approx(1.0)  # unit-diagonal CAD space
    back = read_scan2cad(path)
    assert back[0].id_scan == "room_3" and len(back[0].models) == len(truth.models)
    for a, b in zip(back[0].models, truth.models):
        np.testing.assert_allclose(a.trs.matrix, b.trs.matrix, atol=1e-12)


def test_trs_places_the_cad_file_on_the_object(tmp_path, room):
    """inv(M_scan) . M_cad maps the exported canonical mesh exactly onto the object in the scan."""
    scene, truth = room
    canon = [canonical_source(o.source)[0] for o in scene.objects]
    files = write_cad_models(tmp_path / "cad", canon)
    for o, m in zip(scene.objects, truth.models):
        cad = read_mesh_parts(files[m.id_cad])  # OBJ: its own axes are CAD space (Y up)
        assert [p.name for p in cad] == o.source.part_names and files[m.id_cad].name == cad_file_name(m.id_cad)
        v = np.concatenate([p.vertices for p in cad])
        np.testing.assert_allclose((v.min(0) + v.max(0)) / 2, m.center, atol=1e-7)
        np.testing.assert_allclose((v.max(0) - v.min(0)) / 2, m.bbox, atol=1e-7)
        scan_from_cad = np.linalg.inv(truth.trs.matrix) @ m.trs.matrix
        placed = trimesh.transform_points(v, scan_from_cad)
        np.testing.assert_allclose(placed.min(0), o.gt_vertices.min(0), atol=1e-6)
        np.testing.assert_allclose(placed.max(0), o.gt_vertices.max(0), atol=1e-6)


def test_deformation_becomes_the_anisotropic_scale_of_the_box():
    src = _src([box_part([0.8, 0.5, 0.05], [0, 0, 0.425], "top"), box_part([0.05, 0.4, 0.4], [0.35, 0, 0.2], "leg")])
    params = src.default_parameters().copy()
    params[:, [0, 3]] *= 1.5  # every part 1.5 times wider along x (box centres too)
    world = compose_similarity([1.0, 2.0, 0.0], Rotation.from_euler("z", 30, degrees=True).as_quat(scalar_first=True), 2.0)
    m = object_aligned_model(src, world, params, sym=SYM_NONE)
    np.testing.assert_allclose(m.trs.scale, [3.0, 2.0, 2.0], rtol=1e-9)  # CAD x, y (up), z
    deformed = np.concatenate([p.vertices for p in deform_source_parts(src, params, world)])
    center, half = cad_box(src)
    corners = center + half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    placed = trimesh.transform_points(corners, np.linalg.inv(scan_annotation("x", [m]).trs.matrix) @ m.trs.matrix)
    # the rotated box of the deformed result: same extremes along the object's own axes
    r = world[:3, :3] / 2.0
    np.testing.assert_allclose((placed @ r).min(0), (deformed @ r).min(0), atol=1e-9)
    np.testing.assert_allclose((placed @ r).max(0), (deformed @ r).max(0), atol=1e-9)
    undeformed = object_aligned_model(src, np.eye(4), sym=SYM_NONE)
    np.testing.assert_allclose(undeformed.trs.matrix, np.eye(4), atol=1e-12)  # Q . I . Q^T


def test_rotational_symmetry_is_measured():
    rect = _src([box_part([1.2, 0.6, 0.05], [0, 0, 0.7], "top")] +
                [box_part([0.05, 0.05, 0.7], [x, y, 0.35], f"leg{i}")
                 for i, (x, y) in enumerate([(-0.5, -0.25), (0.5, -0.25), (-0.5, 0.25), (0.5, 0.25)])])
    square = _src([box_part([0.8, 0.8, 0.05], [0, 0, 0.7], "top"), box_part([0.1, 0.1, 0.7], [0, 0, 0.35], "post")])
    cyl = trimesh.creation.cylinder(radius=0.4, height=0.7, sections=64)
    assert rotational_symmetry(rect) == SYM_UP_2
    assert rotational_symmetry(square) == SYM_UP_4
    assert rotational_symmetry(_src([PartMesh(cyl.vertices, cyl.faces, "drum")])) == SYM_UP_INF
    assert rotational_symmetry(_src(box_chair_parts(), cat="chair")) == SYM_NONE


def test_rotation_error_modulo_symmetry_known_answers():
    r = Rotation.from_euler("y", 180, degrees=True).as_matrix()  # half a turn about CAD up
    assert rotation_error_deg(r, np.eye(3), SYM_NONE) == pytest.approx(180.0)
    assert rotation_error_deg(r, np.eye(3), SYM_UP_2) == pytest.approx(0.0, abs=1e-6)
    q = Rotation.from_euler("y", 100, degrees=True).as_matrix()
    assert rotation_error_deg(q, np.eye(3), SYM_UP_4) == pytest.approx(10.0, abs=1e-6)
    tilt = Rotation.from_euler("yx", [77, 12], degrees=True).as_matrix()
    assert rotation_error_deg(tilt, np.eye(3), SYM_UP_INF) == pytest.approx(12.0, abs=1e-6)
    # the closed form against a fine search over the free turn
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = Rotation.random(2, random_state=rng).as_matrix()
        turns = Rotation.from_euler("y", np.linspace(0, 360, 36001)[:, None], degrees=True)
        slow = np.degrees(((Rotation.from_matrix(b) * turns).inv() * Rotation.from_matrix(a)).magnitude().min())
        assert rotation_error_deg(a, b, SYM_UP_INF) == pytest.approx(slow, abs=1e-3)


def test_round_trip_truth_aligns_every_object_and_perturbations_fail(tmp_path, room):
    scene, truth = room
    ann = write_scan2cad(tmp_path / "truth.json", [truth])
    report = evaluate_alignment_files(ann, ann)
    assert report.n_good == report.n_total == len(scene.objects) and report.instance_accuracy == 1.0
    assert all(o["aligned"] and o["error"]["translation"] < 1e-9 for o in report.objects)
    shift = np.eye(4)
    shift[:3, 3] = [0.25, 0.0, 0.0]  # 25 cm, beyond Scan2CAD's 20 cm
    moved = [_moved(truth.models[0], shift)] + list(truth.models[1:])
    rep = evaluate_alignment([ScanAnnotation("room_3", truth.trs, tuple(moved))], [truth])
    assert rep.n_good == len(scene.objects) - 1
    first = rep.objects[0]
    assert not first["aligned"] and first["error"]["translation"] == pytest.approx(0.25, abs=1e-9)
    assert all(o["aligned"] for o in rep.objects[1:])
    near = np.eye(4)
    near[:3, 3] = [0.15, 0.0, 0.0]  # 15 cm: still aligned
    assert evaluate_alignment([ScanAnnotation("room_3", truth.trs, (_moved(truth.models[0], near),) + truth.models[1:])],
                              [truth]).n_good == len(scene.objects)


def test_rotation_and_scale_thresholds_and_symmetry(room):
    scene, truth = room
    i_none = next(i for i, m in enumerate(truth.models) if m.sym == SYM_NONE)
    i_two = next(i for i, m in enumerate(truth.models) if m.sym == SYM_UP_2)  # the room has one

    def about_centre(i, deg, scale=1.0):
        m = truth.models[i]
        c = m.scan_from_centered_cad(truth.trs)[:3, 3]
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix() * scale  # about the scan's up
        t[:3, 3] = c - t[:3, :3] @ c
        models = list(truth.models)
        models[i] = _moved(m, t)
        return evaluate_alignment([ScanAnnotation("room_3", truth.trs, tuple(models))], [truth]).objects[i]

    assert about_centre(i_none, 15)["aligned"] and not about_centre(i_none, 25)["aligned"]
    assert about_centre(i_none, 25)["error"]["rotation_deg"] == pytest.approx(25.0, abs=1e-6)
    assert about_centre(i_none, 0, 1.15)["aligned"] and not about_centre(i_none, 0, 1.25)["aligned"]
    assert about_centre(i_two, 180)["aligned"]  # a half turn of a 2-fold symmetric model
    assert not about_centre(i_none, 180)["aligned"]


def test_matching_is_by_category_unless_same_cad(room):
    scene, truth = room
    renamed = [AlignedModel("other-" + m.id_cad, m.catid_cad, m.sym, m.trs, m.bbox, m.center) for m in truth.models]
    pred = [ScanAnnotation("room_3", truth.trs, tuple(renamed))]
    assert evaluate_alignment(pred, [truth]).instance_accuracy == 1.0
    assert evaluate_alignment(pred, [truth], AlignmentConfig(same_cad=True)).n_good == 0
    wrong_cat = [AlignedModel(m.id_cad, "99999999", m.sym, m.trs, m.bbox, m.center) for m in truth.models]
    rep = evaluate_alignment([ScanAnnotation("room_3", truth.trs, tuple(wrong_cat))], [truth])
    assert rep.n_good == 0 and rep.objects[0]["error"] is None
    missing = evaluate_alignment([ScanAnnotation("other_scan", truth.trs, truth.models)], [truth])
    assert missing.n_good == 0 and missing.missing_scans == ["room_3"]


def test_bad_annotation_files_name_the_file_and_the_entry(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"id_scan": "s", "aligned_models": [{"id_cad": "a", "catid_cad": "c",
                                                                     "trs": {"translation": [0, 0, 0], "rotation": [2, 0, 0, 0], "scale": [1, 1, 1]}}]}]))
    with pytest.raises(InputError, match=r"bad.json.*model 0.*unit quaternion"):
        read_scan2cad(bad)
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not a JSON file"):
        read_scan2cad(bad)
    with pytest.raises(InputError, match="no such"):
        read_scan2cad(tmp_path / "none.json")
    with pytest.raises(ValueError, match="translation_m"):
        AlignmentConfig(translation_m=0)


def test_eval_alignment_cli(tmp_path, room, capsys):
    scene, truth = room
    ann = write_scan2cad(tmp_path / "truth.json", [truth])
    shift = np.eye(4)
    shift[:3, 3] = [0.0, 0.25, 0.0]
    res = write_scan2cad(tmp_path / "res.json", [ScanAnnotation("room_3", truth.trs,
                                                                (_moved(truth.models[0], shift),) + truth.models[1:])])
    assert main(["eval-alignment", str(res), str(ann), "-o", str(tmp_path / "rep.json")]) == 0
    out = capsys.readouterr().out
    n = len(scene.objects)
    assert f"aligned {n - 1} of {n}" in out and "not aligned: room_3 #0" in out and "25.0 cm" in out
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert rep["n_good"] == n - 1 and rep["instance_accuracy"] == pytest.approx((n - 1) / n)
    assert main(["eval-alignment", str(tmp_path / "none.json"), str(ann)]) == 2
