"""Property-based fuzzing of the point and mesh readers.

Random truncations, byte flips and header edits (:mod:`scan2cad_jrd.testing.broken_inputs`) of
small valid files of every format never make a reader raise anything but ``InputError`` naming the
file, and whatever a reader returns is valid (finite points, attributes of the right length, faces
inside their vertices). Examples are derandomised (the same ones every run) and bounded so the
whole module runs in well under 30 s.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from scan2cad_jrd.testing.pcd import write_pcd
from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.meshes import read_mesh_parts, write_mesh, write_scene_glb
from scan2cad_jrd.io.points import read_points, read_scan, write_points
from scan2cad_jrd.structures import PartMesh, PointCloud
from scan2cad_jrd.testing.broken_inputs import NASTY_TOKENS, edit_header, flip_bytes, truncate

POINT_FILES = ("bin.ply", "ascii.ply", "bin.pcd", "ascii.pcd", "packed.pcd", "cloud.npz", "cloud.npy", "cloud.xyz")
MESH_FILES = ("mesh.ply", "mesh.obj", "mesh.stl", "mesh.off", "scene.glb")

FUZZ = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict:
    """name -> bytes of small valid files (120 points with colours, normals and labels; two boxes)."""
    folder = tmp_path_factory.mktemp("fuzz_valid")
    rng = np.random.default_rng(0)
    n = 120
    pts = rng.random((n, 3)) * [2.0, 1.5, 1.0]
    nrm = rng.normal(size=(n, 3))
    cloud = PointCloud(pts, normals=nrm / np.linalg.norm(nrm, axis=1, keepdims=True), colors=rng.random((n, 3)),
                       attributes={"instance": rng.integers(0, 4, n)})
    write_points(folder / "bin.ply", cloud)
    write_points(folder / "cloud.npz", cloud)
    write_points(folder / "cloud.xyz", cloud)
    np.save(folder / "cloud.npy", pts.astype(np.float32))
    o3d = open3d()
    pc = o3d.t.geometry.PointCloud()
    pc.point["positions"] = o3d.core.Tensor(pts.astype(np.float32))
    pc.point["colors"] = o3d.core.Tensor((cloud.colors * 255).astype(np.uint8))
    o3d.t.io.write_point_cloud(str(folder / "ascii.ply"), pc, write_ascii=True)
    o3d.t.io.write_point_cloud(str(folder / "ascii.pcd"), pc, write_ascii=True)
    o3d.t.io.write_point_cloud(str(folder / "bin.pcd"), pc, write_ascii=False)
    grid = pts[:100].astype(np.float32)
    grid[::7] = np.nan
    write_pcd(folder / "packed.pcd", grid, width=10, height=10, data="binary_compressed",
              label=np.arange(100, dtype=np.uint32))
    boxes = [trimesh.creation.box(extents=[0.4, 0.4, 0.05]), trimesh.creation.box(extents=[0.05, 0.05, 0.4])]
    boxes[1].apply_translation([0.1, 0.1, -0.2])
    verts = np.concatenate([boxes[0].vertices, boxes[1].vertices])
    faces = np.concatenate([boxes[0].faces, boxes[1].faces + len(boxes[0].vertices)])
    for name in ("mesh.ply", "mesh.obj", "mesh.stl", "mesh.off"):
        write_mesh(folder / name, verts, faces, vertex_colors=None)
    write_scene_glb(folder / "scene.glb", [PartMesh(b.vertices, b.faces, f"part{i}") for i, b in enumerate(boxes)])
    return {name: (folder / name).read_bytes() for name in POINT_FILES + MESH_FILES}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_cases")


# One mutation: ("truncate", fraction) | ("flip", positions, masks) | ("header", token, replacement).
_positions = st.lists(st.one_of(st.integers(0, 400), st.integers(0, 2**31 - 1)), min_size=1, max_size=8)
MUTATION = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("flip"), _positions, st.lists(st.integers(1, 255), min_size=8, max_size=8)),
    st.tuples(st.just("header"), st.integers(0, 10**6), st.one_of(st.sampled_from(NASTY_TOKENS), st.binary(max_size=6))),
)
MUTATIONS = st.lists(MUTATION, min_size=1, max_size=3)


# Crashes longer fuzzing runs found (kept as explicit examples, so they stay fixed).
KNOWN = (
    [("flip", [28], [1] * 8)],  # a compressed NPZ member: zlib.error escaped
    [("flip", [0, 0, 0, 0, 0, 253], [1, 1, 1, 1, 1, 58, 1, 1])],  # OBJ read as 2-column vertices: ValueError
)


def fuzz(fn):
    """``fn(mutations)`` run on the KNOWN examples and the bounded random ones."""
    for known in KNOWN:
        fn = example(known)(fn)
    return FUZZ(given(MUTATIONS)(fn))


def mutate(data: bytes, mutations) -> bytes:
    for m in mutations:
        if m[0] == "truncate":
            data = truncate(data, int(m[1] * len(data)))
        elif m[0] == "flip":
            data = flip_bytes(data, m[1], m[2])
        else:
            data = edit_header(data, m[1], m[2])
    return data


def _check_cloud(cloud: PointCloud) -> None:
    assert isinstance(cloud, PointCloud) and len(cloud) >= 1
    assert cloud.points.dtype == np.float64 and np.all(np.isfinite(cloud.points))
    for arr in (cloud.normals, cloud.colors, *cloud.attributes.values()):
        assert arr is None or len(arr) == len(cloud)
    if cloud.colors is not None:
        assert np.all((cloud.colors >= 0) & (cloud.colors <= 1))


def _check_parts(parts) -> None:
    assert parts
    for p in parts:
        assert isinstance(p, PartMesh) and len(p.faces) > 0
        assert np.all(np.isfinite(p.vertices)) and p.faces.min() >= 0 and p.faces.max() < len(p.vertices)


def _outcome(fn, path: Path, check) -> None:
    """``fn(path)`` returns something ``check`` accepts or raises InputError naming ``path``."""
    try:
        result = fn(path)
    except InputError as e:
        assert e.path == os.fspath(path), (e.path, str(e))
        return
    check(result)


@pytest.mark.parametrize("name", POINT_FILES)
def test_point_readers_survive_corruption(name, valid, scratch):
    path = scratch / f"fuzz_{name}"

    @fuzz
    def run(mutations):
        path.write_bytes(mutate(valid[name], mutations))
        _outcome(read_points, path, _check_cloud)
        _outcome(read_scan, path, _check_cloud)

    run()


@pytest.mark.parametrize("name", MESH_FILES)
def test_mesh_readers_survive_corruption(name, valid, scratch):
    path = scratch / f"fuzz_{name}"

    @fuzz
    def run(mutations):
        path.write_bytes(mutate(valid[name], mutations))
        _outcome(read_mesh_parts, path, _check_parts)
        _outcome(read_scan, path, _check_cloud)

    run()


def test_the_valid_files_read(valid, scratch):
    """The starting files are valid: an unmutated file reads (so the fuzz tests mutate real data)."""
    for name in POINT_FILES + MESH_FILES:
        path = scratch / f"valid_{name}"
        path.write_bytes(valid[name])
        _check_cloud(read_scan(path))
        if name in MESH_FILES:
            _check_parts(read_mesh_parts(path))


def test_mutations_change_the_header():
    data = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n2\n"
    assert edit_header(data, 6, b"-1") == data.replace(b"vertex 2", b"vertex -1")
    assert truncate(data, 3) == b"ply" and truncate(data, 10**9) == data
    assert flip_bytes(data, [0], [0x20]) == b"P" + data[1:]
