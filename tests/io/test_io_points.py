"""Point I/O: round trips (PLY/NPZ/XYZ with colours, normals, integer attributes), PCD variants,
text/NPY inputs, NaN handling, read_scan on meshes, and the shared PCL scans."""
from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.errors import DependencyError, InputError
from scan2cad_jrd.io.meshes import write_mesh, write_scene_glb
from scan2cad_jrd.io.points import read_points, read_scan, write_points
from scan2cad_jrd.structures import PartMesh, PointCloud
from scan2cad_jrd.testing.pcd import write_pcd


@pytest.fixture()
def cloud():
    rng = np.random.default_rng(7)
    n = 200
    return PointCloud(
        points=rng.normal(size=(n, 3)) * 3.0,
        normals=rng.normal(size=(n, 3)),
        colors=rng.random((n, 3)),
        attributes={"instance": rng.integers(-3, 20, n), "label": rng.integers(0, 2**31 - 1, n)},
    )


@pytest.mark.parametrize("ext, color_atol", [("ply", 0.5 / 255 + 1e-6), ("npz", 0.0), ("xyz", 1e-8)])
def test_points_round_trip(tmp_path, cloud, ext, color_atol):
    path = write_points(tmp_path / f"c.{ext}", cloud)
    back = read_points(path)
    np.testing.assert_array_equal(back.points, cloud.points)  # exact: double / 17 digits
    np.testing.assert_allclose(back.normals, cloud.normals, atol=1e-7, rtol=0)
    np.testing.assert_allclose(back.colors, cloud.colors, atol=color_atol, rtol=0)
    assert set(back.attributes) == {"instance", "label"}
    for k, v in cloud.attributes.items():
        np.testing.assert_array_equal(back.attributes[k], v)
        assert back.attributes[k].dtype == np.int64
    assert back.source_file == str(path)


def test_points_round_trip_without_optional_fields(tmp_path):
    c = PointCloud(points=np.arange(12, dtype=float).reshape(4, 3))
    for ext in ("ply", "npz", "xyz"):
        back = read_points(write_points(tmp_path / f"p.{ext}", c))
        np.testing.assert_array_equal(back.points, c.points)
        assert back.colors is None and back.normals is None and back.attributes == {}


def test_ply_attributes_are_standard_vertex_properties(tmp_path, cloud):
    write_points(tmp_path / "c.ply", cloud)
    head = (tmp_path / "c.ply").read_bytes()[:600]
    for line in (b"property double x", b"property uchar red", b"property int instance", b"property int label"):
        assert line in head


def test_write_points_rejects_unwritable(tmp_path, cloud):
    big = PointCloud(points=np.zeros((2, 3)), attributes={"id": np.array([0, 2**40])})
    with pytest.raises(ValueError, match="int32"):
        write_points(tmp_path / "b.ply", big)
    bad = PointCloud(points=np.zeros((2, 3)), attributes={"red": np.array([0, 1])})
    with pytest.raises(ValueError, match="reserved"):
        write_points(tmp_path / "b.npz", bad)
    with pytest.raises(InputError, match="cannot write"):
        write_points(tmp_path / "b.pcd", cloud)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("data", ["binary_compressed", "binary", "ascii"])
def test_organised_nan_holed_pcd(tmp_path, data, caplog):
    rng = np.random.default_rng(3)
    w, h = 16, 9
    pts = rng.random((w * h, 3)).astype(np.float32)
    holes = rng.choice(w * h, 30, replace=False)
    pts[holes] = np.nan
    pts[5, 2] = np.inf
    rgb = rng.integers(0, 256, (w * h, 3))
    label = rng.integers(0, 7, w * h)
    write_pcd(tmp_path / "o.pcd", pts, width=w, height=h, data=data, rgb=rgb, label=label)
    with caplog.at_level(logging.INFO, logger="scan2cad_jrd.io.points"):
        c = read_points(tmp_path / "o.pcd")
    keep = np.isfinite(pts).all(1)
    assert len(c) == keep.sum() == w * h - len(set(holes) | {5})
    np.testing.assert_array_equal(c.points, pts[keep].astype(np.float64))
    np.testing.assert_allclose(c.colors * 255, rgb[keep], atol=1e-4)
    np.testing.assert_array_equal(c.attributes["label"], label[keep])
    np.testing.assert_array_equal(c.attributes["pixel"], np.flatnonzero(keep))  # row * width + col
    assert f"dropped {w * h - keep.sum()} of {w * h}" in caplog.text


def test_open3d_written_pcd(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.random((50, 3))))
    o3d.io.write_point_cloud(str(tmp_path / "u.pcd"), pc, compressed=True)
    c = read_points(tmp_path / "u.pcd")
    np.testing.assert_allclose(c.points, np.asarray(pc.points), atol=1e-6)
    assert "pixel" not in c.attributes  # unorganised


def test_text_formats(tmp_path):
    (tmp_path / "a.xyz").write_text("0 0 0\n1 2 3\n\n4 5 6\n")
    np.testing.assert_array_equal(read_points(tmp_path / "a.xyz").points, [[0, 0, 0], [1, 2, 3], [4, 5, 6]])
    (tmp_path / "b.txt").write_text("0 0 0 255 0 0\n1 1 1 0 255 0\n")
    np.testing.assert_allclose(read_points(tmp_path / "b.txt").colors, [[1, 0, 0], [0, 1, 0]])
    (tmp_path / "c.csv").write_text("X,Y,Z,red,green,blue,instance\n0,0,0,0,0,255,4\n1,1,1,255,255,255,5\n")
    c = read_points(tmp_path / "c.csv")
    np.testing.assert_allclose(c.colors, [[0, 0, 1], [1, 1, 1]])
    np.testing.assert_array_equal(c.attributes["instance"], [4, 5])
    (tmp_path / "e.xyz").write_text("1 2 3 0.5\n4 5 6 0.7\n")  # unnamed 4th column (intensity): ignored
    e = read_points(tmp_path / "e.xyz")
    np.testing.assert_array_equal(e.points, [[1, 2, 3], [4, 5, 6]])
    assert e.colors is None and e.attributes == {}
    (tmp_path / "d.csv").write_text("1;2;3\n4;5;6\n")
    np.testing.assert_array_equal(read_points(tmp_path / "d.csv", units_scale=0.5).points, [[0.5, 1, 1.5], [2, 2.5, 3]])


def test_npy_and_npz(tmp_path):
    pts = np.random.default_rng(1).random((10, 3))
    np.save(tmp_path / "p.npy", pts)
    np.testing.assert_array_equal(read_points(tmp_path / "p.npy").points, pts)
    np.savez(tmp_path / "p.npz", points=pts, colors=(pts * 255).astype(np.uint8), part=np.arange(10), weights=pts[:, 0])
    c = read_points(tmp_path / "p.npz")
    np.testing.assert_allclose(c.colors, (pts * 255).astype(np.uint8) / 255.0, atol=1e-6)
    assert list(c.attributes) == ["part"]  # float 'weights' is not an integer attribute
    np.save(tmp_path / "bad.npy", np.zeros((10, 4)))
    with pytest.raises(InputError, match=r"\(N, 3\).*\(10, 4\)"):
        read_points(tmp_path / "bad.npy")
    np.savez(tmp_path / "nopts.npz", xyz=pts)
    with pytest.raises(InputError, match="'points'"):
        read_points(tmp_path / "nopts.npz")


def test_nan_points_dropped_with_count(tmp_path, caplog):
    (tmp_path / "n.xyz").write_text("0 0 0\nnan 1 1\n1 inf 2\n2 2 2\n")
    with caplog.at_level(logging.INFO, logger="scan2cad_jrd.io.points"):
        c = read_points(tmp_path / "n.xyz")
    np.testing.assert_array_equal(c.points, [[0, 0, 0], [2, 2, 2]])
    assert "dropped 2 of 4 points" in caplog.text
    # a warning, so that it shows with -q too
    assert [r.levelno for r in caplog.records if "dropped 2 of 4" in r.getMessage()] == [logging.WARNING]


def _o3d_ply(path, points):
    import open3d as o3d

    pc = o3d.t.geometry.PointCloud()
    pc.point["positions"] = o3d.core.Tensor(points)
    assert o3d.t.io.write_point_cloud(str(path), pc)
    return path


@pytest.mark.parametrize("dtype, offset, warned", [
    (np.float32, 5e6, True),  # UTM northing in metres, stored as float32: 0.5 m steps
    (np.float64, 5e6, False),
    (np.float32, 100.0, False),
])
@pytest.mark.parametrize("fmt", ["ply", "npy"])
def test_float32_precision_warning_for_utm_sized_coordinates(tmp_path, caplog, dtype, offset, warned, fmt):
    pts = (np.random.default_rng(0).random((500, 3)) * 10 + offset).astype(dtype)
    path = tmp_path / f"utm.{fmt}"
    if fmt == "ply":
        _o3d_ply(path, pts)
    else:
        np.save(path, pts)
    with caplog.at_level(logging.WARNING, logger="scan2cad_jrd.io.points"):
        c = read_points(path)
    assert len(c) == 500
    hits = [r.getMessage() for r in caplog.records if "float32" in r.getMessage()]
    assert bool(hits) == warned
    if warned:
        assert str(path) in hits[0] and "0.5 apart" in hits[0]


def test_las_without_laspy_names_the_install(tmp_path, monkeypatch):
    (tmp_path / "s.las").write_bytes(b"LASF" + bytes(400))
    monkeypatch.setitem(sys.modules, "laspy", None)  # make `import laspy` fail even if installed
    with pytest.raises(DependencyError, match="pip install laspy"):
        read_points(tmp_path / "s.las")


def test_read_scan_mesh_vertices_with_colors(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    col = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    write_mesh(tmp_path / "m.ply", v, [[0, 1, 2], [0, 2, 3]], vertex_colors=col)
    s = read_scan(tmp_path / "m.ply")
    np.testing.assert_allclose(s.points, v, atol=1e-7)
    np.testing.assert_allclose(s.colors, col, atol=1e-6)
    np.testing.assert_array_equal(s.attributes["part"], 0)
    pts_only = read_scan(write_points(tmp_path / "p.ply", PointCloud(points=v)))  # a PLY without faces
    np.testing.assert_array_equal(pts_only.points, v)


def test_read_scan_surface_sampling(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    col = np.tile([0.2, 0.4, 0.6], (8, 1))
    col[0] = [1.0, 1.0, 1.0]
    write_mesh(tmp_path / "b.ply", box.vertices, box.faces, vertex_colors=col)
    s1 = read_scan(tmp_path / "b.ply", sample_surface=500, seed=4)
    s2 = read_scan(tmp_path / "b.ply", sample_surface=500, seed=4)
    s3 = read_scan(tmp_path / "b.ply", sample_surface=500, seed=5)
    assert len(s1) == 500
    np.testing.assert_array_equal(s1.points, s2.points)  # seeded
    assert not np.array_equal(s1.points, s3.points)
    np.testing.assert_allclose(np.abs(s1.points).max(1), 0.5, atol=1e-6)  # every sample on a face
    # each sample's normal is the normal of the face it lies on: +-1 along the axis where |p| = 0.5
    axis = np.argmax(np.abs(s1.points), axis=1)
    np.testing.assert_allclose(s1.normals[np.arange(500), axis], np.sign(s1.points[np.arange(500), axis]), atol=1e-6)
    # colours: barycentric interpolation, checked against a per-point loop
    m = trimesh.load(tmp_path / "b.ply", process=False)
    vc = m.visual.vertex_colors[:, :3] / 255.0
    tri = m.triangles
    ref = []
    for p in s1.points:
        d = [np.linalg.norm(trimesh.triangles.closest_point(tri[i : i + 1], p[None])[0] - p) for i in range(len(tri))]
        i = int(np.argmin(d))
        bary = trimesh.triangles.points_to_barycentric(tri[i : i + 1], p[None])[0]
        ref.append(bary @ vc[m.faces[i]])
    np.testing.assert_allclose(s1.colors, np.array(ref), atol=2e-3)


def test_read_scan_multi_part_glb_and_y_up(tmp_path):
    a = trimesh.creation.box(extents=[1, 1, 1])
    parts = [PartMesh(a.vertices, a.faces, "a"), PartMesh(a.vertices + [3, 0, 0], a.faces, "b")]
    write_scene_glb(tmp_path / "s.glb", parts)
    s = read_scan(tmp_path / "s.glb", sample_surface=400, seed=0)
    np.testing.assert_array_equal(s.attributes["part"], (s.points[:, 0] > 1.5).astype(int))
    write_points(tmp_path / "y.npz", PointCloud(points=[[0, 1, 0], [0, 0, 1]]))
    np.testing.assert_allclose(read_scan(tmp_path / "y.npz", up_axis="y").points, [[0, 0, 1], [0, -1, 0]], atol=1e-12)


@pytest.mark.shared
def test_shared_pcl_scans_read(shared_data, capsys):
    files = sorted((shared_data / "scans" / "pcl").glob("*.pcd"))
    assert len(files) == 4
    for f in files:
        c = read_points(f)
        assert len(c) > 10_000 and np.all(np.isfinite(c.points))
        assert c.colors is not None and 0.0 <= c.colors.min() and c.colors.max() <= 1.0
        assert np.abs(c.points).max() < 20.0  # metres, depth-sensor range
        with capsys.disabled():
            print(f"\n  {f.name}: {len(c)} finite points; attributes {sorted(c.attributes)}")
    organised = read_points(shared_data / "scans" / "pcl" / "table_scene_mug_stereo_textured.pcd")
    assert len(organised) < 640 * 480  # NaN pixels dropped
    assert organised.attributes["pixel"].max() < 640 * 480


def test_las_round_trip_when_laspy_installed(tmp_path):
    laspy = pytest.importorskip("laspy", reason="laspy is optional (pip install laspy)")
    rng = np.random.default_rng(2)
    pts = np.round(rng.random((40, 3)) * 10, 3)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    rgb = rng.integers(0, 65536, (40, 3))
    las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    las.classification = rng.integers(0, 10, 40)
    las.write(str(tmp_path / "s.las"))
    c = read_points(tmp_path / "s.las")
    np.testing.assert_allclose(c.points, pts, atol=1e-9)
    np.testing.assert_allclose(c.colors, rgb / 65535.0, atol=1e-6)
    np.testing.assert_array_equal(c.attributes["classification"], las.classification)
    (tmp_path / "bad.las").write_bytes(b"LASF" + bytes(50))
    with pytest.raises(InputError, match="could not be read as LAS"):
        read_points(tmp_path / "bad.las")
