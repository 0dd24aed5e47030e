"""Gravity from camera orientations and the floor plane; metric scale hints."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.photos.gravity import (
    GravityConfig,
    ScaleHint,
    estimate_gravity,
    find_floor_plane,
    resolve_scale,
    rotation_to_z,
    up_from_cameras,
)
from scan2cad_jrd.synth.cameras import look_at


def _angle(a, b):
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return np.degrees(np.arccos(np.clip(a @ b, -1, 1)))


def _orbit(n, rng, arc_deg=120.0, roll_deg=2.0, height=1.5, radius=3.0, target_z=0.3):
    """Upright cameras on an arc, looking down at a target, each rolled by a small random angle."""
    poses = []
    for a in np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, n)):
        eye = [radius * np.cos(a), radius * np.sin(a), height + rng.normal(0, 0.1)]
        m = look_at(eye, [rng.normal(0, 0.2), rng.normal(0, 0.2), target_z])
        roll = Rotation.from_rotvec([0, 0, np.radians(rng.normal(0, roll_deg))]).as_matrix()
        m[:3, :3] = m[:3, :3] @ roll
        poses.append(m)
    return np.stack(poses)


def _to_sfm(poses, points, rng):
    """Apply a random similarity (as SfM's arbitrary frame would): returns poses, points, sfm_from_world."""
    s = 0.37
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    t = rng.normal(0, 2, 3)
    sfm_from_world = np.eye(4)
    sfm_from_world[:3, :3], sfm_from_world[:3, 3] = s * R, t
    out = poses.copy()
    out[:, :3, :3] = R @ poses[:, :3, :3]
    out[:, :3, 3] = poses[:, :3, 3] @ (s * R).T + t
    return out, points @ (s * R).T + t, sfm_from_world


def test_up_from_cameras_orbit():
    rng = np.random.default_rng(0)
    poses = _orbit(12, rng)
    up = up_from_cameras(poses)
    assert _angle(up, [0, 0, 1]) < 1.5
    # A frame change moves "up" with it.
    sfm, _, m = _to_sfm(poses, np.zeros((1, 3)), rng)
    assert _angle(up_from_cameras(sfm), m[:3, :3] @ [0, 0, 1]) < 1.5


def test_up_from_cameras_one_heading():
    """All cameras face one way (a facade): up is the mean up axis with the common right axis removed."""
    rng = np.random.default_rng(1)
    poses = []
    for x in np.linspace(-1, 1, 6):
        m = look_at([x, -3.0, 1.6], [x, 0.0, 1.6])
        m[:3, :3] = m[:3, :3] @ Rotation.from_rotvec([0, 0, np.radians(rng.normal(0, 2))]).as_matrix()
        poses.append(m)
    assert _angle(up_from_cameras(np.stack(poses)), [0, 0, 1]) < 1.5


def test_floor_fixes_pitch_of_one_heading():
    """Cameras of one heading all pitched down 25 degrees: the cameras cannot tell pitch from tilt
    (the estimate is 25 degrees off), the floor plane can."""
    rng = np.random.default_rng(6)
    poses = np.stack([look_at([x, -3.0, 1.6], [x, 0.0, 1.6 - 3 * np.tan(np.radians(25))]) for x in np.linspace(-1, 1, 6)])
    assert _angle(up_from_cameras(poses), [0, 0, 1]) == pytest.approx(25.0, abs=1e-6)
    g = estimate_gravity(poses, _room_points(rng))
    assert g.method == "cameras+floor" and _angle(g.up_sfm, [0, 0, 1]) < 0.5
    assert g.camera_floor_angle_deg == pytest.approx(25.0, abs=0.5)


def test_up_from_cameras_exif_rotated():
    """Photos stored sideways (EXIF orientation 6): the camera's up axis is -x."""
    rng = np.random.default_rng(2)
    poses = _orbit(8, rng, roll_deg=0.0)
    rot = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()  # stored image rotated in-plane
    sideways = poses.copy()
    sideways[:, :3, :3] = poses[:, :3, :3] @ rot.T
    up_c = np.tile(rot @ [0, -1, 0], (len(poses), 1))
    assert _angle(up_from_cameras(sideways, up_c), [0, 0, 1]) < 1e-6
    assert _angle(up_from_cameras(sideways), [0, 0, 1]) > 45


def test_up_from_cameras_shape_check():
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        up_from_cameras(np.eye(4))


def _room_points(rng, n=4000):
    """Floor (z=0, 4x4 m), two walls and a ceiling at z=2.5, plus a box on the floor."""
    floor = np.c_[rng.uniform(-2, 2, (n, 2)), rng.normal(0, 0.003, n)]
    ceiling = np.c_[rng.uniform(-2, 2, (n // 2, 2)), 2.5 + rng.normal(0, 0.003, n // 2)]
    wall = np.c_[np.full(n // 2, 2.0), rng.uniform(-2, 2, n // 2), rng.uniform(0, 2.5, n // 2)]
    wall2 = np.c_[rng.uniform(-2, 2, n // 2), np.full(n // 2, -2.0), rng.uniform(0, 2.5, n // 2)]
    box = np.c_[rng.uniform(-0.3, 0.3, (n // 4, 2)), rng.uniform(0, 0.8, n // 4)]
    return np.concatenate([floor, ceiling, wall, wall2, box])


def test_find_floor_plane_skips_walls_and_ceiling():
    rng = np.random.default_rng(3)
    pts = _room_points(rng)
    cams = _orbit(8, rng, radius=1.5)[:, :3, 3]
    up_guess = Rotation.from_rotvec([0.2, 0.1, 0]).apply([0, 0, 1])  # 12.8 degrees off
    n, d, inliers = find_floor_plane(pts, up_guess, cams)
    assert _angle(n, [0, 0, 1]) < 0.5 and abs(d) < 0.01 and inliers >= 3000


def test_find_floor_plane_is_repeatable():
    """The floor search is the project's seeded RANSAC: the same points and seed give the same plane
    to the last bit (Open3D's segment_plane did not); another seed finds the same floor."""
    rng = np.random.default_rng(8)
    pts = _room_points(rng)
    cams = _orbit(8, rng, radius=1.5)[:, :3, 3]
    a = find_floor_plane(pts, [0, 0, 1], cams)
    b = find_floor_plane(pts, [0, 0, 1], cams)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:] == b[1:]
    c = find_floor_plane(pts, [0, 0, 1], cams, GravityConfig(seed=1))
    assert _angle(c[0], a[0]) < 0.1 and abs(c[1] - a[1]) < 1e-3


def test_estimate_gravity_sfm_frame():
    rng = np.random.default_rng(4)
    poses = _orbit(10, rng, radius=1.5, roll_deg=3.0)
    pts = _room_points(rng)
    sfm_poses, sfm_pts, sfm_from_world = _to_sfm(poses, pts, rng)
    g = estimate_gravity(sfm_poses, sfm_pts)
    assert g.method == "cameras+floor" and not g.scale_known and g.scale == 1.0
    true_up = sfm_from_world[:3, :3] @ [0, 0, 1]
    assert _angle(g.up_sfm, true_up) < 0.5
    assert _angle(g.up_from_cameras, true_up) < 3.0
    # The gravity frame puts the floor at z = 0 and the ceiling at +2.5 * 0.37 (SfM units).
    z = (sfm_pts @ g.gravity_from_sfm[:3, :3].T + g.gravity_from_sfm[:3, 3])[:, 2]
    assert abs(np.median(z[:4000])) < 0.005
    assert np.median(z[4000:6000]) == pytest.approx(2.5 * 0.37, abs=0.01)
    R = g.gravity_from_sfm[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_estimate_gravity_with_scale_and_without_floor():
    rng = np.random.default_rng(5)
    poses = _orbit(10, rng)
    sfm_poses, _, sfm_from_world = _to_sfm(poses, np.zeros((1, 3)), rng)
    names = {f"{i:03d}.jpg": p[:3, 3] for i, p in enumerate(sfm_poses)}
    true = np.linalg.norm(poses[0, :3, 3] - poses[5, :3, 3])
    scale, known = resolve_scale(ScaleHint(cameras=("000.jpg", "005.jpg"), distance=true), names)
    assert known and scale == pytest.approx(1 / 0.37)
    g = estimate_gravity(sfm_poses, None, scale=scale, scale_known=known)
    assert g.method == "cameras" and g.floor_plane is None and g.scale_known
    m = g.gravity_from_sfm
    assert np.cbrt(np.linalg.det(m[:3, :3])) == pytest.approx(1 / 0.37)
    # Metric distances come back.
    c = sfm_poses[:, :3, 3] @ m[:3, :3].T
    assert np.linalg.norm(c[0] - c[5]) == pytest.approx(true)
    # Mean viewing direction maps to +Y.
    v = (m[:3, :3] / g.scale) @ sfm_poses[:, :3, 2].mean(0)
    assert v[1] > 0 and abs(v[0]) < 1e-6 * np.linalg.norm(v) + 1e-9


def test_resolve_scale_variants():
    assert resolve_scale(None) == (1.0, False)
    assert resolve_scale(ScaleHint(scale=2.5)) == (2.5, True)
    assert resolve_scale(ScaleHint(points=((0, 0, 0), (0, 3, 4)), distance=10.0)) == (2.0, True)
    with pytest.raises(InputError, match="distance"):
        resolve_scale(ScaleHint(points=((0, 0, 0), (1, 0, 0))))
    with pytest.raises(InputError, match="not registered"):
        resolve_scale(ScaleHint(cameras=("a", "b"), distance=1.0), {"a": (0, 0, 0)})
    with pytest.raises(InputError, match="coincide"):
        resolve_scale(ScaleHint(points=((1, 1, 1), (1, 1, 1)), distance=1.0))
    with pytest.raises(InputError, match="positive"):
        resolve_scale(ScaleHint(scale=-1.0))


def test_rotation_to_z():
    up = np.array([0.3, -0.5, 0.8])
    R = rotation_to_z(up, forward=[1, 0, 0])
    np.testing.assert_allclose(R @ (up / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)
    f = R @ np.array([1.0, 0, 0])
    assert f[1] > 0 and abs(f[0]) < 1e-12
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_gravity_config_validation():
    with pytest.raises(InputError):
        GravityConfig(max_floor_angle_deg=95)
