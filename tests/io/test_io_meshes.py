"""Mesh I/O: round trips for PLY/OBJ/STL/OFF/GLB, GLB part names and order, node transforms,
Y-up conversion, OBJ objects/groups, and the shared IKEA / Poly Haven files."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.meshes import (
    Z_UP_FROM_Y_UP,
    merge_parts,
    read_mesh,
    read_mesh_parts,
    write_mesh,
    write_scene_glb,
)
from scan2cad_jrd.structures import PartMesh


def _box(center, half, name):
    m = trimesh.creation.box(extents=2 * np.asarray(half, float))
    return PartMesh(vertices=m.vertices + np.asarray(center, float), faces=m.faces, name=name)


def _tri_set(vertices, faces, decimals=5):
    """Faces as a sorted set of corner-coordinate tuples (independent of vertex order)."""
    tris = np.round(vertices[faces], decimals)
    return sorted(tuple(sorted(map(tuple, t))) for t in tris)


@pytest.fixture()
def parts():
    return [
        _box([0.0, 0.0, 0.2], [0.25, 0.25, 0.02], "02_seat"),
        _box([-0.2, -0.2, 0.1], [0.02, 0.02, 0.1], "00_leg1"),
        _box([0.0, 0.22, 0.45], [0.25, 0.02, 0.25], "01_back"),
    ]


@pytest.mark.parametrize("ext, atol", [("ply", 1e-7), ("obj", 1e-11), ("off", 1e-9), ("glb", 1e-7)])
def test_write_read_mesh_round_trip_keeps_vertex_order(tmp_path, ext, atol):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(30, 3))
    f = rng.integers(0, 30, size=(40, 3))
    path = write_mesh(tmp_path / f"m.{ext}", v, f, vertex_colors=rng.random((30, 3)))
    rv, rf = read_mesh(path)
    assert rv.dtype == np.float64 and rf.dtype == np.int64
    np.testing.assert_allclose(rv, v, atol=atol, rtol=0)
    np.testing.assert_array_equal(rf, f)


def test_stl_round_trip_merges_corners(tmp_path, parts):
    box = parts[0]
    write_mesh(tmp_path / "b.stl", box.vertices, box.faces)
    rv, rf = read_mesh(tmp_path / "b.stl")
    assert rv.shape == (8, 3) and rf.shape == (12, 3)  # STL corners merged back to 8 vertices
    assert _tri_set(rv, rf) == _tri_set(box.vertices, box.faces)


def test_ply_vertex_colors_written_as_uchar(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    colors = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0.5]])
    write_mesh(tmp_path / "c.ply", v, [[0, 1, 2]], vertex_colors=colors)
    m = trimesh.load(tmp_path / "c.ply", process=False)
    np.testing.assert_array_equal(m.visual.vertex_colors[:, :3], np.round(colors * 255).astype(np.uint8))
    assert b"property uchar red" in (tmp_path / "c.ply").read_bytes()[:400]


def test_glb_scene_round_trip_names_order_and_geometry(tmp_path, parts):
    path = write_scene_glb(tmp_path / "s.glb", parts, colors=[(1.0, 0, 0), None, (0, 0, 255)])
    back = read_mesh_parts(path)
    assert [p.name for p in back] == ["02_seat", "00_leg1", "01_back"]  # names AND order preserved
    for a, b in zip(parts, back):
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-7, rtol=0)  # glTF stores float32
        np.testing.assert_array_equal(b.faces, a.faces)


def test_glb_repeated_and_empty_names_made_unique(tmp_path, parts):
    a, b, c = parts
    same = [PartMesh(a.vertices, a.faces, "leg"), PartMesh(b.vertices, b.faces, "leg"), PartMesh(c.vertices, c.faces, "")]
    back = read_mesh_parts(write_scene_glb(tmp_path / "u.glb", same))
    assert [p.name for p in back] == ["leg", "leg_1", "part_2"]


def test_glb_y_up_write_and_read_round_trip(tmp_path, parts):
    path = write_scene_glb(tmp_path / "y.glb", parts, up_axis="y")
    raw = read_mesh_parts(path, up_axis="z")  # read without conversion: the file frame is Y-up
    np.testing.assert_allclose(raw[0].vertices, parts[0].vertices @ Z_UP_FROM_Y_UP, atol=1e-7)
    back = read_mesh_parts(path, up_axis="y")
    for a, b in zip(parts, back):
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-7, rtol=0)


def test_y_up_rotation_known_answer(tmp_path):
    # A Y-up file: a triangle reaching 2 up (+Y) and 1 towards the glTF front (+Z).
    v = np.array([[0, 0, 0], [0, 2, 0], [0, 0, 1]], float)
    write_mesh(tmp_path / "t.ply", v, [[0, 1, 2]])
    rv, _ = read_mesh(tmp_path / "t.ply", up_axis="y")
    np.testing.assert_allclose(rv, [[0, 0, 0], [0, 0, 2], [0, -1, 0]], atol=1e-7)  # +Y -> +Z, +Z -> -Y
    assert np.isclose(np.linalg.det(Z_UP_FROM_Y_UP), 1.0)


def test_units_scale_and_bad_arguments(tmp_path, parts):
    p = parts[0]
    write_mesh(tmp_path / "b.ply", p.vertices * 1000.0, p.faces)
    (rv, _) = read_mesh(tmp_path / "b.ply", units_scale=0.001)
    np.testing.assert_allclose(rv, p.vertices, atol=1e-6)
    with pytest.raises(ValueError, match="up_axis"):
        read_mesh(tmp_path / "b.ply", up_axis="x")
    with pytest.raises(ValueError, match="units_scale"):
        read_mesh(tmp_path / "b.ply", units_scale=0.0)


def test_glb_node_transforms_are_applied(tmp_path, parts):
    scene = trimesh.Scene()
    box = parts[0]
    t = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    t[:3, 3] = [1.0, 2.0, 3.0]
    scene.add_geometry(trimesh.Trimesh(box.vertices, box.faces, process=False), node_name="moved", geom_name="g", transform=t)
    scene.export(tmp_path / "t.glb")
    (back,) = read_mesh_parts(tmp_path / "t.glb", up_axis="z")
    assert back.name == "moved"
    np.testing.assert_allclose(back.vertices, box.vertices @ t[:3, :3].T + t[:3, 3], atol=1e-6)


def test_obj_objects_and_groups_become_parts(tmp_path):
    (tmp_path / "o.obj").write_text(
        "o first\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"
        "o second\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 5 6 7\n"
    )
    got = read_mesh_parts(tmp_path / "o.obj")
    assert [(p.name, p.vertices.shape, p.faces.shape) for p in got] == [("first", (4, 3), (2, 3)), ("second", (3, 3), (1, 3))]
    np.testing.assert_allclose(got[1].vertices, [[5, 5, 5], [6, 5, 5], [5, 6, 5]])
    (tmp_path / "g.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\ng top\nf 1 2 3\ng side\nf 1 3 4\nf 1 2 4\n")
    got = read_mesh_parts(tmp_path / "g.obj")
    assert [(p.name, len(p.faces)) for p in got] == [("top", 1), ("side", 2)]
    v, f = read_mesh(tmp_path / "g.obj")
    assert v.shape == (7, 3) and f.shape == (3, 3)  # merged: 3 + 4 vertices, 1 + 2 faces


def test_obj_quads_are_triangulated(tmp_path):
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    (part,) = read_mesh_parts(tmp_path / "q.obj")
    assert part.faces.shape == (2, 3) and part.name == "q"


def test_merge_parts_offsets(parts):
    v, f = merge_parts(parts)
    assert v.shape == (24, 3) and f.shape == (36, 3)
    np.testing.assert_array_equal(f[12:24], parts[1].faces + 8)
    with pytest.raises(ValueError):
        merge_parts([])


def test_write_rejects_bad_arrays(tmp_path):
    with pytest.raises(ValueError, match=r"\(N, 3\).*\(4, 2\)"):
        write_mesh(tmp_path / "x.ply", np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="outside"):
        write_mesh(tmp_path / "x.ply", np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"vertex_colors.*\(2, 3\)"):
        write_mesh(tmp_path / "x.ply", np.zeros((3, 3)), [[0, 1, 2]], vertex_colors=np.zeros((2, 3)))
    with pytest.raises(InputError, match="cannot write"):
        write_mesh(tmp_path / "x.fbx", np.zeros((3, 3)), [[0, 1, 2]])
    assert not list(tmp_path.iterdir())  # nothing half-written


@pytest.mark.shared
def test_shared_ikea_glbs_keep_part_names(shared_data):
    files = sorted((shared_data / "cad" / "ikea").glob("*.glb"))
    assert len(files) >= 30
    for f in files:
        parts = read_mesh_parts(f, up_axis="z")  # glTF files, but Z up (see scan2cad_jrd/io/up_axis.py)
        names = [p.name for p in parts]
        assert len(parts) >= 2, f
        assert names == sorted(names) and all(n[:2].isdigit() and n[2] == "_" for n in names), (f.name, names)
        assert all(len(p.faces) > 0 for p in parts)
        size = np.ptp(np.concatenate([p.vertices for p in parts]), axis=0)
        assert 0.05 < size.max() < 2.0, (f.name, size)  # metres, small furniture
    lack = read_mesh_parts(shared_data / "cad" / "ikea" / "table_lack_0825.glb", up_axis="z")
    assert [p.name for p in lack] == ["00_leg1", "01_leg2", "02_leg3", "03_leg4", "04_table"]


@pytest.mark.shared
def test_shared_polyhaven_y_up_stands_on_floor(shared_data):
    for f in sorted((shared_data / "cad" / "polyhaven").glob("*.glb")):
        v, _ = read_mesh(f, up_axis="y")
        lo, hi = v.min(0), v.max(0)
        assert abs(lo[2]) < 0.02, (f.name, lo)  # Z-up after conversion: the model stands on z = 0
        assert hi[2] > 0.3, (f.name, hi)
