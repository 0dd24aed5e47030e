"""Bad input -> InputError naming the file and the reason (one test per kind of problem)."""
from __future__ import annotations

import os

import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.meshes import read_mesh, read_mesh_parts, write_mesh, write_scene_glb
from scan2cad_jrd.io.points import read_points, read_scan, write_points
from scan2cad_jrd.structures import PartMesh, PointCloud
from scan2cad_jrd.testing.pcd import write_pcd

PNG = b"\x89PNG\r\n\x1a\n" + bytes(64)


def _raises(fn, path, *words):
    """Call ``fn(path)``; check the InputError names the file and contains each of ``words``."""
    with pytest.raises(InputError) as info:
        fn(path)
    err = info.value
    assert err.path == os.fspath(path) and str(path) in str(err)
    for w in words:
        assert w in err.reason, (w, err.reason)
    return err


@pytest.fixture()
def good_ply(tmp_path):
    rng = np.random.default_rng(0)
    return write_points(tmp_path / "good.ply", PointCloud(points=rng.random((500, 3)), colors=rng.random((500, 3))))


def test_missing_path(tmp_path):
    _raises(read_points, tmp_path / "nope.ply", "no such file")
    _raises(read_mesh, tmp_path / "nope.glb", "no such file")


def test_directory_instead_of_file(tmp_path):
    (tmp_path / "scan.ply").mkdir()
    _raises(read_points, tmp_path / "scan.ply", "is a directory")
    _raises(read_mesh_parts, tmp_path / "scan.ply", "is a directory")


def test_path_inside_missing_folder(tmp_path):
    _raises(read_points, tmp_path / "no_dir" / "scan.pcd", "does not exist", "no_dir")


def test_broken_symlink(tmp_path):
    link = tmp_path / "link.ply"
    link.symlink_to(tmp_path / "gone.ply")
    _raises(read_points, link, "broken symbolic link")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can read files with mode 000")
def test_permission_denied(good_ply):
    os.chmod(good_ply, 0)
    try:
        _raises(read_points, good_ply, "permission denied")
    finally:
        os.chmod(good_ply, 0o644)


def test_empty_file(tmp_path):
    for name, fn in (("e.ply", read_points), ("e.pcd", read_points), ("e.glb", read_mesh), ("e.xyz", read_points)):
        (tmp_path / name).write_bytes(b"")
        _raises(fn, tmp_path / name, "empty")


def test_truncated_binary_ply(tmp_path, good_ply):
    data = good_ply.read_bytes()
    (tmp_path / "t.ply").write_bytes(data[: len(data) // 2])
    _raises(read_points, tmp_path / "t.ply", "truncated PLY")


def test_truncated_ascii_ply(tmp_path):
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n"
    )
    _raises(read_points, tmp_path / "a.ply", "truncated PLY", "4 rows")


def test_corrupt_ply_header(tmp_path, good_ply):
    (tmp_path / "h.ply").write_bytes(good_ply.read_bytes()[:60])  # cut inside the header
    _raises(read_points, tmp_path / "h.ply", "end_header")


def test_truncated_mesh_ply(tmp_path):
    rng = np.random.default_rng(0)
    write_mesh(tmp_path / "m.ply", rng.random((30, 3)), rng.integers(0, 30, (40, 3)))
    data = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[:-25])  # faces cut short
    _raises(read_mesh, tmp_path / "t.ply", "could not be read as PLY")


@pytest.mark.parametrize("data", ["binary_compressed", "binary", "ascii"])
def test_truncated_pcd(tmp_path, data):
    pts = np.random.default_rng(0).random((400, 3))
    write_pcd(tmp_path / "f.pcd", pts, width=20, height=20, data=data)
    raw = (tmp_path / "f.pcd").read_bytes()
    (tmp_path / "t.pcd").write_bytes(raw[: len(raw) * 2 // 3])
    _raises(read_points, tmp_path / "t.pcd", "truncated PCD")


def test_corrupt_pcd_data(tmp_path):
    pts = np.random.default_rng(0).random((400, 3))
    write_pcd(tmp_path / "f.pcd", pts, width=20, height=20)
    raw = bytearray((tmp_path / "f.pcd").read_bytes())
    start = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n") + 8
    raw[start : start + 600] = b"\xff" * 600  # garbage LZF control bytes (back references)
    (tmp_path / "c.pcd").write_bytes(bytes(raw))
    _raises(read_points, tmp_path / "c.pcd", "PCD")


def test_corrupt_pcd_header(tmp_path):
    (tmp_path / "h.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\n")
    _raises(read_points, tmp_path / "h.pcd", "no DATA line")
    (tmp_path / "p.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 2\nPOINTS 5\nDATA ascii\n")
    _raises(read_points, tmp_path / "p.pcd", "POINTS 5 != WIDTH 3 x HEIGHT 2")


def test_png_named_ply(tmp_path):
    (tmp_path / "img.ply").write_bytes(PNG)
    _raises(read_points, tmp_path / "img.ply", "not a PLY file", "PNG")
    _raises(read_mesh, tmp_path / "img.ply", "not a PLY file", "PNG")
    _raises(read_scan, tmp_path / "img.ply", "not a PLY file")


def test_text_named_glb(tmp_path):
    (tmp_path / "notes.glb").write_text("these are my notes\n")
    _raises(read_mesh_parts, tmp_path / "notes.glb", "not a binary glTF", "text")


def test_png_named_pcd_and_npz(tmp_path):
    (tmp_path / "img.pcd").write_bytes(PNG)
    _raises(read_points, tmp_path / "img.pcd", "not a PCD file", "PNG")
    (tmp_path / "img.npz").write_bytes(PNG)
    _raises(read_points, tmp_path / "img.npz", "not a NumPy .npz")


def test_truncated_glb(tmp_path):
    parts = [PartMesh(np.eye(3), [[0, 1, 2]], "p")]
    data = write_scene_glb(tmp_path / "s.glb", parts).read_bytes()
    (tmp_path / "t.glb").write_bytes(data[: len(data) // 2])
    _raises(read_mesh, tmp_path / "t.glb", "truncated GLB")


def test_nan_coordinates_dropped_and_all_nan_rejected(tmp_path):
    (tmp_path / "some.xyz").write_text("nan 0 0\n1 1 1\ninf 2 2\n")
    assert len(read_points(tmp_path / "some.xyz")) == 1
    (tmp_path / "all.xyz").write_text("nan 0 0\n1 nan 1\n-inf 2 2\n")
    _raises(read_points, tmp_path / "all.xyz", "no finite points", "all 3")
    pts = np.full((16, 3), np.nan, np.float32)
    write_pcd(tmp_path / "all.pcd", pts, width=4, height=4)
    _raises(read_points, tmp_path / "all.pcd", "no finite points")


def test_fewer_than_min_points(tmp_path, good_ply):
    assert len(read_points(good_ply, min_points=500)) == 500
    _raises(lambda p: read_points(p, min_points=501), good_ply, "only 500", "min_points=501")


def test_mesh_without_faces(tmp_path, good_ply):
    _raises(read_mesh, good_ply, "no faces")
    _raises(read_mesh_parts, good_ply, "no faces")


def test_unknown_extension(tmp_path):
    (tmp_path / "scan.e57").write_bytes(b"ASTM-E57" + bytes(32))
    _raises(read_points, tmp_path / "scan.e57", "unknown point cloud file extension '.e57'")
    _raises(read_mesh, tmp_path / "scan.e57", "unknown mesh file extension")
    (tmp_path / "noext").write_bytes(b"1 2 3\n")
    _raises(read_points, tmp_path / "noext", "'(none)'")


def test_garbage_text_points(tmp_path):
    (tmp_path / "g.xyz").write_text("1 2 3\n4 five 6\n")
    _raises(read_points, tmp_path / "g.xyz", "corrupt text")
    (tmp_path / "two.xyz").write_text("1 2\n3 4\n")
    _raises(read_points, tmp_path / "two.xyz", "at least 3 columns")


def test_text_column_beyond_int64_is_not_a_garbage_attribute(tmp_path):
    path = tmp_path / "labels.xyz"
    path.write_text("# x y z label\n0 0 0 1e30\n1 1 1 2\n")
    cloud = read_points(path)
    assert "label" not in cloud.attributes  # 1e30 is no integer label (it used to become -2**63)
    assert len(cloud) == 2
