"""CPU two-view densification on rendered views with exact poses (known answer: the true surface)."""
import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.geometry.surface import point_mesh_distance
from scan2cad_jrd.photos.densify import (
    DenseConfig,
    StereoView,
    densify_pair,
    densify_views,
    fuse_points,
    load_view,
    select_pairs,
)
from scan2cad_jrd.synth.cameras import PinholeIntrinsics, camera_from_world, look_at
from scan2cad_jrd.synth.noise import NoiseConfig
from scan2cad_jrd.synth.scanner import ScannerConfig, scan_meshes
from scan2cad_jrd.synth.scenes import compose_scene
from scan2cad_jrd.synth.textures import render_photos

INTR = PinholeIntrinsics.from_fov(400, 300, 70.0)


@pytest.fixture(scope="module")
def room(photo_helpers):
    scene = compose_scene(photo_helpers.ROOM_CONFIG, seed=0)
    v, f = photo_helpers.merged_mesh(scene)
    return scene, v, f


def _view(scene, pose, name):
    img = render_photos(scene, [pose], INTR, seed=5)[0]
    return StereoView(np.ascontiguousarray(img[:, :, ::-1]), INTR.matrix, np.zeros(4), camera_from_world(pose), name)


def _sparse(scene, pose):
    """Surface points seen by the camera on a coarse grid (stand-ins for SfM points)."""
    cfg = ScannerConfig(width=40, height=30, fov_x_deg=70.0, noise=NoiseConfig.clean(), max_range=20.0)
    return scan_meshes(scene.labelled_meshes(), [pose], cfg).points


def _check_surface(points, v, f, depth):
    d = point_mesh_distance(points, v, f)
    # Measured: median 0.3 % of the depth, 99.6 % of the points within 4 % (a 0.3 px disparity
    # error at f = 286 px, B = 0.3 m, z = 2.7 m is 2.6 cm, about 1 % of the depth).
    assert np.median(d) < 0.006 * depth
    assert np.mean(d < 0.02 * depth) > 0.95
    return d


def _pair_poses(offset):
    eye = np.array([-1.2, -1.4, 1.5])
    target = np.array([0.3, 0.6, 0.4])
    a = look_at(eye, target)
    b = look_at(eye + a[:3, :3] @ np.asarray(offset, float), target + 0.05 * np.array([1.0, 0, 0]))
    return a, b, float(np.linalg.norm(target - eye))


def test_densify_pair_sideways(room):
    scene, v, f = room
    pa, pb, depth = _pair_poses([0.3, 0.0, 0.0])
    a, b = _view(scene, pa, "a"), _view(scene, pb, "b")
    sparse = _sparse(scene, pa)
    pts, col = densify_pair(a, b, sparse_points=sparse)
    assert pts.shape[1] == 3 and col.shape == pts.shape and col.dtype == np.float32
    assert len(pts) > 0.3 * INTR.width * INTR.height
    assert 0.0 <= col.min() and col.max() <= 1.0
    _check_surface(pts, v, f, depth)
    # Swapped order (the second view is then on the left): the pair is turned round internally.
    pts2, _ = densify_pair(b, a, sparse_points=sparse)
    assert abs(len(pts2) - len(pts)) < 0.3 * len(pts)
    _check_surface(pts2, v, f, depth)


def test_densify_pair_vertical_baseline(room):
    scene, v, f = room
    pa, pb, depth = _pair_poses([0.0, -0.3, 0.0])  # camera y is down: the second view is higher
    a, b = _view(scene, pa, "a"), _view(scene, pb, "b")
    pts, _ = densify_pair(a, b, sparse_points=_sparse(scene, pa))
    assert len(pts) > 0.2 * INTR.width * INTR.height
    _check_surface(pts, v, f, depth)


def test_densify_pair_needs_depth_range(room):
    scene, _, _ = room
    pa, pb, _ = _pair_poses([0.3, 0.0, 0.0])
    a, b = _view(scene, pa, "a"), _view(scene, pb, "b")
    pts, col = densify_pair(a, b)
    assert pts.shape == (0, 3) and col.shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        densify_pair(StereoView(a.image[:, :, 0], a.K, a.dist, a.cam_from_world), b)


def test_densify_views_fuses(room):
    scene, v, f = room
    pa, pb, depth = _pair_poses([0.3, 0.0, 0.0])
    _, pc, _ = _pair_poses([0.6, 0.0, 0.0])
    poses = [pa, pb, pc]
    views = [_view(scene, p, str(i)) for i, p in enumerate(poses)]
    sparse = _sparse(scene, pb)
    vis = np.ones((len(sparse), 3), bool)
    cloud, pairs = densify_views(views, sparse, vis, DenseConfig(partners_per_image=1))
    assert len(pairs) >= 2 and all(n > 0 for _, _, n in pairs)
    assert cloud.units == "sfm" and len(cloud) > 1000 and cloud.colors.shape == (len(cloud), 3)
    d = point_mesh_distance(cloud.points, v, f)
    assert np.median(d) < 0.01 * depth


def test_fuse_points_voxel_and_outliers():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 1, (20000, 2)), np.zeros(20000)]
    far = rng.uniform(-5, 5, (20, 3)) + [0, 0, 10]
    cloud = fuse_points([plane, far], [np.zeros((20000, 3), np.float32), np.ones((20, 3), np.float32)], voxel=0.02)
    # A 1 m square at 2 cm voxels holds at most 51 x 51 cells; isolated far points are removed.
    assert 2000 < len(cloud) <= 51 * 51
    assert np.abs(cloud.points[:, 2]).max() < 1e-9
    empty = fuse_points([], [], voxel=0.01)
    assert len(empty) == 0


def test_select_pairs_prefers_sideways_baseline():
    target = np.zeros(3)
    eyes = [np.array([0.0, -3.0, 0.0]), np.array([0.6, -3.0, 0.0]), np.array([0.0, -2.0, 0.0]), np.array([-0.2, -3.0, 0.0])]
    cfw = np.stack([camera_from_world(look_at(e, target)) for e in eyes])
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, (200, 3))
    vis = np.ones((200, 4), bool)
    pairs = select_pairs(cfw, pts, vis, DenseConfig(partners_per_image=1, min_triangulation_deg=2.0))
    chosen = {(i, j) for i, j, _ in pairs}
    # (0, 2) and (2, 3) are forward motion; (0, 3) has a ~3.8 degree angle, (0, 1) ~11 degrees.
    assert (0, 1) in chosen and (0, 2) not in chosen and (2, 3) not in chosen
    scores = {(i, j): s for i, j, s in pairs}
    assert list(scores) == sorted(scores, key=lambda k: -scores[k])
    # No shared points: no pairs.
    assert select_pairs(cfw, pts, np.zeros((200, 4), bool)) == []
    with pytest.raises(ValueError, match="visibility"):
        select_pairs(cfw, pts, vis[:, :3])


def test_dense_config_validation():
    with pytest.raises(InputError):
        DenseConfig(block_size=4)
    with pytest.raises(InputError):
        DenseConfig(min_triangulation_deg=10, max_triangulation_deg=5)


def test_load_view_scales_K(tmp_path):
    import cv2

    img = (np.random.default_rng(0).random((300, 400, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    K = np.array([[400.0, 0, 200], [0, 400, 150], [0, 0, 1]])
    v = load_view(tmp_path / "a.png", K, np.zeros(4), np.eye(4), 200, "a")
    assert v.image.shape == (150, 200, 3)
    np.testing.assert_allclose(v.K, [[200, 0, 100], [0, 200, 75], [0, 0, 1]])
    # K given for a camera of twice the file's size (a model made from the full-size photos).
    v2 = load_view(tmp_path / "a.png", 2 * K * [[1], [1], [0.5]], np.zeros(4), np.eye(4), 1000, camera_size=(800, 600))
    assert v2.image.shape == (300, 400, 3)
    np.testing.assert_allclose(v2.K, K)
    with pytest.raises(InputError, match="cannot read"):
        load_view(tmp_path / "missing.png", K, np.zeros(4), np.eye(4), 200)
