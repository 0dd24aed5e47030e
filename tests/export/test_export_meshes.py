"""Exported meshes: part deformation, placement, named GLB nodes, cleaned watertight PLY/OBJ."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from scan2cad_jrd.export.meshes import (box_local_coordinates, clean_part, deform_source_cage, deform_source_parts,
                                        deformed_source_meshes, export_object_meshes, merge_clean, write_scene)
from scan2cad_jrd.geometry.cage import CageFit, cage_template, source_cages
from scan2cad_jrd.export.results import compose_similarity
from scan2cad_jrd.io.meshes import read_mesh_parts
from scan2cad_jrd.structures import CADSource, PartMesh


def _box(extents, centre, name, label="part"):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return PartMesh(m.vertices, m.faces, name=name, label=label)


def _source():
    return CADSource("chair_7", [_box([0.5, 0.5, 0.05], [0, 0, 0.45], "00_seat", "seat"),
                                 _box([0.5, 0.05, 0.5], [0, 0.225, 0.75], "01_back", "back"),
                                 _box([0.05, 0.05, 0.45], [0.2, -0.2, 0.2], "02_leg", "leg")], category="chair")


def _params(src, seed=0):
    rng = np.random.default_rng(seed)
    p = src.default_parameters().copy()
    p[:, :3] += rng.uniform(-0.05, 0.05, size=(src.n_parts, 3))
    p[:, 3:] *= rng.uniform(0.7, 1.5, size=(src.n_parts, 3))
    return p


def _reference_deform(src, params, m):
    """Slow per-vertex reference: u = (v - c) / h, v' = c' + h' u, then x = R v' + t."""
    out = []
    for i, part in enumerate(src.parts):
        c, h = src.box_centers[i], src.box_half_extents[i]
        verts = []
        for v in part.vertices:
            u = (v - c) / h
            w = params[i, :3] + params[i, 3:] * u
            verts.append(m[:3, :3] @ w + m[:3, 3])
        out.append(np.array(verts))
    return out


def test_deformation_matches_reference_and_box_corners():
    src, params = _source(), _params(_source())
    m = compose_similarity([1.0, -2.0, 0.3], Rotation.from_euler("z", 40, degrees=True).as_quat(scalar_first=True), 1.7)
    parts = deform_source_parts(src, params, m)
    for got, want in zip(parts, _reference_deform(src, params, m)):
        np.testing.assert_allclose(got.vertices, want, rtol=0, atol=1e-12)
    # in the object frame each deformed box spans exactly c' +- h'
    local = deform_source_parts(src, params)
    for p, q in zip(local, params):
        np.testing.assert_allclose(p.vertices.min(0), q[:3] - q[3:], atol=1e-12)
        np.testing.assert_allclose(p.vertices.max(0), q[:3] + q[3:], atol=1e-12)
    assert [p.name for p in parts] == src.part_names and [p.label for p in parts] == src.part_labels


def test_default_parameters_are_the_identity():
    src = _source()
    for a, b in zip(deform_source_parts(src, src.default_parameters()), src.parts):
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-12)


def test_flat_part_stays_flat():
    flat = PartMesh(np.array([[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]], float), np.array([[0, 1, 2]]), name="flat")
    src = CADSource("f", [flat])
    local, part = box_local_coordinates(src)
    assert np.all(local[:, 2] == 0) and np.all(part == 0)
    p = src.default_parameters()
    p[0, 2], p[0, 5] = 0.8, 0.1
    (out,) = deform_source_parts(src, p)
    np.testing.assert_allclose(out.vertices[:, 2], 0.8)


def test_export_files_glb_nodes_and_watertight_cleaned_meshes(tmp_path):
    src, params = _source(), _params(_source(), 1)
    m = compose_similarity([0.5, 0.5, 0.0], Rotation.from_euler("xyz", [10, -20, 75], degrees=True).as_quat(scalar_first=True), 2.0)
    om = export_object_meshes(tmp_path / "obj", src, params, m)
    back = read_mesh_parts(om.glb)
    assert [p.name for p in back] == ["00_seat", "01_back", "02_leg"]
    for got, want in zip(back, om.parts):
        np.testing.assert_allclose(got.vertices, want.vertices, atol=1e-5)  # GLB stores float32
    expected_volume = 8 * np.prod(params[:, 3:], axis=1).sum() * 2.0 ** 3
    for path in (om.ply, om.obj):
        mesh = trimesh.load(path, process=False, force="mesh")
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert len(mesh.vertices) == 24 and len(mesh.faces) == 36  # 3 boxes, welded corners
        assert mesh.volume == pytest.approx(expected_volume, rel=1e-6)  # positive: faces point outwards
    ply = trimesh.load(om.ply, process=False)
    normals = np.asarray(ply.vertex_normals)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    text = om.obj.read_text()
    # the OBJ carries the mesh's own normals (the PLY's), one per vertex, in vertex order
    vn = np.array([[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("vn ")])
    np.testing.assert_allclose(vn, om.mesh.vertex_normals, atol=1e-8)
    np.testing.assert_allclose(vn, normals, atol=1e-6)
    assert [ln[2:] for ln in text.splitlines() if ln.startswith("g ")] == ["00_seat", "01_back", "02_leg"]


def test_cleaning_welds_duplicates_drops_degenerates_and_orients_outwards():
    box = trimesh.creation.box(extents=[1, 2, 3])
    soup_v = box.vertices[box.faces].reshape(-1, 3)  # every face with its own vertices
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)[:, ::-1]  # and inward-facing
    extra_v = np.vstack([soup_v, [[5, 5, 5]]])  # an unreferenced vertex
    extra_f = np.vstack([soup_f, soup_f[:1], [[0, 0, 1]]])  # a duplicate and a zero-area face
    v, f = clean_part(extra_v, extra_f)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert len(v) == 8 and len(f) == 12
    assert mesh.is_watertight and mesh.volume == pytest.approx(6.0)


def test_open_input_stays_open_and_reflection_keeps_outward_faces():
    box = trimesh.creation.box(extents=[1, 1, 1])
    open_box = CADSource("o", [PartMesh(box.vertices, box.faces[2:], name="open")])
    mesh = merge_clean(deform_source_parts(open_box, open_box.default_parameters()))
    assert not trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).is_watertight
    closed = CADSource("c", [PartMesh(box.vertices, box.faces, name="box")])
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    (part,) = deform_source_parts(closed, closed.default_parameters(), mirror)
    assert trimesh.Trimesh(part.vertices, part.faces, process=False).volume == pytest.approx(1.0)


def test_scene_nodes_are_instance_source_part(tmp_path):
    src = _source()
    a = deform_source_parts(src, src.default_parameters())
    b = deform_source_parts(src, _params(src), compose_similarity([2, 0, 0], [1, 0, 0, 0], 1.0))
    path = write_scene(tmp_path / "scene.glb", [(0, "chair_7", a), (3, "chair 7/b", b)])
    names = [p.name for p in read_mesh_parts(path)]
    assert names == ["0_chair_7_00_seat", "0_chair_7_01_back", "0_chair_7_02_leg",
                     "3_chair-7-b_00_seat", "3_chair-7-b_01_back", "3_chair-7-b_02_leg"]


def test_bad_parameters_raise_value_error_with_shape():
    src = _source()
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        deform_source_parts(src, np.zeros((2, 6)))


def _cage_around(src, subdivisions=1):
    verts = np.concatenate([p.vertices for p in src.parts])
    tpl, faces = cage_template(subdivisions)
    cage = source_cages(torch.from_numpy(verts)[None], torch.from_numpy(tpl), 0.1)[0].numpy()
    return cage, faces


def test_identity_cage_exports_the_source_meshes_unchanged(tmp_path):
    src = _source()
    rest, faces = _cage_around(src)
    parts = deform_source_cage(src, CageFit(rest, rest.copy(), faces))
    for a, b in zip(parts, src.parts):
        np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(a.faces, b.faces)
        assert (a.name, a.label) == (b.name, b.label)
    # the dispatcher and the exporter take a CageFit where they take part boxes
    out = export_object_meshes(tmp_path, src, CageFit(rest, rest.copy(), faces), np.eye(4))
    mesh = trimesh.load(out.ply)
    lo = np.concatenate([p.vertices for p in src.parts]).min(0)
    hi = np.concatenate([p.vertices for p in src.parts]).max(0)
    np.testing.assert_allclose(mesh.bounds, np.stack([lo, hi]), atol=1e-6)


def test_affine_cage_moves_the_meshes_affinely_then_placed():
    # mean-value coordinates reproduce linear functions: an affine map of the cage maps every vertex
    src = _source()
    rest, faces = _cage_around(src, 2)
    a = np.array([[1.3, 0.1, 0.0], [0.0, 0.8, 0.2], [0.05, 0.0, 1.1]])
    t = np.array([0.1, -0.2, 0.05])
    xyzw = Rotation.from_euler("z", 30, degrees=True).as_quat()
    m = compose_similarity([1.0, 2.0, 0.0], np.roll(xyzw, 1), 1.5)
    parts = deformed_source_meshes(src, CageFit(rest, rest @ a.T + t, faces), m)
    for p, ref in zip(parts, src.parts):
        want = (ref.vertices @ a.T + t) @ (m[:3, :3]).T + m[:3, 3]
        np.testing.assert_allclose(p.vertices, want, rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        CageFit(rest, rest[:5], faces)
    with pytest.raises(ValueError, match="CageFit"):
        deform_source_cage(src, rest)
