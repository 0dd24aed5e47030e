"""Wall removal bands: measured on the wall's own surface, keeping what protrudes from the wall."""
import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.support import SupportConfig, find_support, remove_support
from scan2cad_jrd.frontend.walls import WallBandConfig, wall_bands, wall_fragments, wall_mask, wall_surface_mask, \
    wall_surfaces
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.box_rooms import sample_boxes

WALL = np.array([1.0, 0.0, 0.0, 0.0])  # the plane x = 0, normal +x into the room


def _wall(rng, n=6000, noise=0.003, width=3.0, height=2.4):
    """Points of a wall at x = 0 (x: Gaussian noise)."""
    return np.c_[rng.normal(0.0, noise, n), rng.uniform(0, width, n), rng.uniform(0, height, n)]


def _box(lo, hi, rng, density=4000.0):
    """Points on a box's faces, without a face lying in the wall plane x = 0 (unseen)."""
    pts = sample_boxes([(np.asarray(lo, float), np.asarray(hi, float))], density, rng, bottom=True)
    return pts[np.abs(pts[:, 0]) > 1e-9]


def test_band_measured_on_the_wall_surface_only():
    rng = np.random.default_rng(0)
    wall = _wall(rng, noise=0.0)
    wall[:, 0] = rng.uniform(-0.03, 0.03, len(wall))  # a thick wall: uniform +-3 cm about the plane
    # a cabinet against the wall: its side panels and top run perpendicular to the wall, up to 8 cm
    cabinet = _box([0.0, 1.0, 0.0], [0.5, 1.6, 0.9], rng)
    pts = np.r_[wall, cabinet]
    (band,) = wall_bands(pts, [WALL])
    (alone,) = wall_bands(wall, [WALL])
    assert alone == pytest.approx(0.024, abs=0.005)  # the 90 % quantile of U(-3, 3) cm
    assert band == pytest.approx(alone, abs=0.002)  # the cabinet's panels do not widen it


def test_protruding_shelf_and_box_are_kept():
    rng = np.random.default_rng(1)
    wall = _wall(rng)
    shelf = _box([0.0, 0.5, 1.2], [0.3, 1.5, 1.23], rng, 20000)  # a shelf leaving the wall plane
    box = _box([0.0, 2.0, 0.0], [0.5, 2.5, 0.6], rng)  # a box pushed against the wall
    pts = np.r_[wall, shelf, box]
    bands = wall_bands(pts, [WALL])
    drop = wall_mask(pts, [WALL], bands)
    n_w, n_s = len(wall), len(shelf)
    assert drop[:n_w].mean() > 0.99
    lost_shelf, lost_box = drop[n_w:n_w + n_s].mean(), drop[n_w + n_s:].mean()
    assert lost_shelf < 0.02 and lost_box < 0.02
    # the flat band removes every point within it: the shelf and box lose their first 2 cm
    flat = pts[:, 0] <= bands[0]
    assert flat[n_w:n_w + n_s].mean() > 0.05 and flat[n_w + n_s:].mean() > 0.02


def test_points_behind_the_wall_go():
    rng = np.random.default_rng(2)
    wall = _wall(rng)
    behind = _box([-1.0, 0.5, 0.5], [-0.5, 1.0, 1.0], rng)  # another room, behind the wall
    pts = np.r_[wall, behind]
    drop = wall_mask(pts, [WALL], wall_bands(pts, [WALL]))
    assert drop[len(wall):].all() and drop[:len(wall)].mean() > 0.999


def test_mask_with_given_normals_matches_estimated():
    rng = np.random.default_rng(3)
    wall = _wall(rng, n=3000, noise=0.0)
    top = np.c_[rng.uniform(0, 0.3, 2000), rng.uniform(0, 1, 2000), np.full(2000, 1.0)]
    pts = np.r_[wall, top]
    normals = np.r_[np.tile([1.0, 0, 0], (len(wall), 1)), np.tile([0, 0, 1.0], (len(top), 1))]
    a = wall_mask(pts, [WALL], [0.04], normals=normals)
    b = wall_mask(pts, [WALL], [0.04])
    assert np.mean(a != b) < 0.01
    assert a[:len(wall)].all() and a[len(wall):].sum() == np.count_nonzero(top[:, 0] <= 0.005)


def test_support_keeps_furniture_backs_at_a_thick_wall():
    """find_support + remove_support on a room whose wall is 6 cm thick with a desk against it."""
    rng = np.random.default_rng(4)
    floor = np.c_[rng.uniform(0, 4, 30000), rng.uniform(0, 4, 30000), rng.normal(0, 0.003, 30000)]
    wall = _wall(rng, 12000, width=4.0)
    wall[:, 0] = rng.uniform(-0.06, 0.0, len(wall))
    wall2 = _wall(rng, 12000, width=4.0)[:, [1, 0, 2]]
    desk = _box([0.0, 1.0, 0.7], [0.6, 2.2, 0.75], rng, 8000)
    cloud = PointCloud(np.r_[floor, wall, wall2, desk].astype(np.float64))
    sup = find_support(cloud, SupportConfig(wall_keep_protrusions=True))
    kept = remove_support(cloud, sup).kept_index
    off = len(floor) + len(wall) + len(wall2)
    lost = 1 - np.isin(np.arange(off, off + len(desk)), kept).mean()
    assert len(sup.wall_planes) == 2
    assert lost < 0.02
    old = remove_support(cloud, find_support(cloud, SupportConfig(wall_keep_protrusions=False, wall_columns=False))).kept_index
    assert 1 - np.isin(np.arange(off, off + len(desk)), old).mean() > lost + 0.02


def _thick_wall_with_cabinet(rng):
    """An 8 cm thick noisy wall at x in [-4, 4] cm (its local normals point anywhere) with a cabinet
    pushed against it (x in [0, 50] cm); the wall behind the cabinet is hidden (not sampled)."""
    wall = _wall(rng, 20000, noise=0.0)
    wall[:, 0] = rng.uniform(-0.04, 0.04, len(wall))
    hidden = (wall[:, 1] > 1.0) & (wall[:, 1] < 1.6) & (wall[:, 2] < 0.9)
    cabinet = _box([0.0, 1.0, 0.0], [0.5, 1.6, 0.9], rng)
    return wall[~hidden], cabinet


SURFACE = SupportConfig(wall_columns=True).wall_surface()  # the floor's settings: 2-8 cm bands, 5 cm columns, 2.5 sigma


def test_wall_as_floor_keeps_a_cabinet_and_removes_a_noisy_wall():
    """Known answer: the wall's surface is the median of its layer (x = 0) and its band 2.5 / 1.96 x
    the 97.5 % depth behind it (5 cm), which costs the cabinet's side panels and top their first
    5 cm of 50 with a flat band; the column rule keeps them (the column in front of them runs on
    into the cabinet, < 1 % lost) and still removes the wall (> 97 %): only wall points within the
    5 cm column radius of the cabinet's outline on the wall stay."""
    rng = np.random.default_rng(5)
    wall, cabinet = _thick_wall_with_cabinet(rng)
    pts = np.r_[wall, cabinet]
    n_w = len(wall)
    (surface,) = wall_surfaces(pts, [WALL], SURFACE)
    assert np.median(surface.band) == pytest.approx(2.5 / 1.96 * 0.039, abs=0.005)  # 97.5 % of 4 cm below its median
    drop = wall_surface_mask(pts, [WALL], [surface], SURFACE)
    assert (pts[n_w:, 0] <= 0.04).mean() > 0.05  # what a flat band at the wall's front costs the cabinet
    assert drop[n_w:].mean() < 0.01
    assert drop[:n_w].mean() > 0.97
    kept = wall[~drop[:n_w]]  # beside the cabinet (within the radius of its outline on the wall)
    assert ((kept[:, 1] > 0.95) & (kept[:, 1] < 1.65) & (kept[:, 2] < 0.95)).all()
    # the normal rule on the same wall keeps much of it: its normals are too noisy to tell it by
    assert wall_mask(pts, [WALL], wall_bands(pts, [WALL]))[:n_w].mean() < 0.9


def test_wall_as_floor_follows_a_warped_wall():
    """A wall bent 5 cm back in its middle (x = -5 cm sin(pi y / 3 m)), 3 mm noise, with a box
    pushed against its deepest part: the surface follows the bend, so the band stays near the
    2 cm minimum (one plane through the wall's front needs 5 cm and more) and the box keeps its
    back; the wall goes."""
    rng = np.random.default_rng(8)
    wall = _wall(rng, 20000, noise=0.003)
    wall[:, 0] -= 0.05 * np.sin(np.pi * wall[:, 1] / 3.0)
    hidden = (wall[:, 1] > 1.2) & (wall[:, 1] < 1.8) & (wall[:, 2] < 0.6)
    wall = wall[~hidden]
    box = _box([-0.045, 1.2, 0.0], [0.4, 1.8, 0.6], rng)
    box = box[box[:, 0] > -0.044]  # its back, flat against the wall, is unseen
    pts = np.r_[wall, box]
    (surface,) = wall_surfaces(pts, [WALL], SURFACE)
    assert np.median(surface.band) < 0.03
    drop = wall_surface_mask(pts, [WALL], [surface], SURFACE)
    assert drop[:len(wall)].mean() > 0.99
    assert drop[len(wall):].mean() < 0.02
    assert (pts[len(wall):, 0] <= 0.05).mean() > 0.1  # a flat band that removes this wall cuts the box


def test_wall_as_floor_ignores_sparse_noise_in_front_and_what_lies_behind():
    rng = np.random.default_rng(6)
    wall = _wall(rng, 20000, noise=0.015)
    spray = np.c_[rng.uniform(0.1, 0.2, 60), rng.uniform(0, 3, 60), rng.uniform(0, 2.4, 60)]  # flying pixels
    behind = _box([-0.5, 0.5, 0.5], [-0.1, 1.0, 1.0], rng)  # behind the wall
    pts = np.r_[wall, spray, behind]
    (surface,) = wall_surfaces(pts, [WALL], SURFACE)
    drop = wall_surface_mask(pts, [WALL], [surface], SURFACE)
    assert drop[:len(wall)].mean() > 0.99  # a 2.5 sigma band: the Gaussian's 0.6 % tail stays
    assert not drop[len(wall):len(wall) + len(spray)].any()
    assert drop[len(wall) + len(spray):].all()


def test_wall_as_floor_needs_an_object_not_another_wall_or_the_floor():
    """Two walls meeting in a corner and a floor, each in the others' columns: none of them keeps
    the others' band points (walls and the floor band carry no column)."""
    rng = np.random.default_rng(7)
    wall_x = _wall(rng, 10000, noise=0.004)
    wall_y = _wall(rng, 10000, noise=0.004)[:, [1, 0, 2]]
    floor = np.c_[rng.uniform(0, 3, 20000), rng.uniform(0, 3, 20000), rng.normal(0, 0.004, 20000)]
    pts = np.r_[wall_x, wall_y, floor]
    planes = [WALL, np.array([0.0, 1.0, 0.0, 0.0])]
    surfaces = wall_surfaces(pts, planes, SURFACE)
    floor_band = np.abs(pts[:, 2]) <= 0.02
    n = len(wall_x) + len(wall_y)
    drop = wall_surface_mask(pts, planes, surfaces, SURFACE, not_carrier=floor_band)
    assert drop[:n].mean() > 0.999
    # without being told the floor band, the floor keeps the foot of each wall (a 5 cm strip)
    loose = wall_surface_mask(pts, planes, surfaces, SURFACE)
    assert (pts[:n][~loose[:n], 2] < 0.08).all() and (~loose[:n]).mean() > 0.005


def test_wall_fragments_are_pieces_that_reach_no_further_than_the_zone():
    """A 4 cm deep picture frame hung 2 cm in front of a wall (a piece wholly within 8 cm of it) is
    wall; a cabinet whose side panels start at the wall (within 8 cm there) and reach 50 cm into
    the room is not, nor is a box standing free 5 cm in front of the wall's zone."""
    rng = np.random.default_rng(9)
    wall = _wall(rng, 10000, noise=0.003)
    frame = _box([0.02, 0.3, 1.2], [0.06, 0.9, 1.7], rng, 8000)
    cabinet = _box([0.0, 1.5, 0.0], [0.5, 2.1, 0.9], rng)
    free = _box([0.13, 2.5, 0.0], [0.5, 2.9, 0.4], rng)
    pts = np.r_[wall, frame, cabinet, free]
    (surface,) = wall_surfaces(pts, [WALL], SURFACE)
    drop = wall_surface_mask(pts, [WALL], [surface], SURFACE)
    n_w, n_f, n_c = len(wall), len(frame), len(cabinet)
    frag = wall_fragments(pts, [WALL], [surface], ~drop, 0.08, 0.04, 0.1)
    assert not drop[n_w:n_w + n_f].all()  # the band alone leaves the frame's front and sides
    assert (frag | drop)[n_w:n_w + n_f].all() and not (frag & drop).any()
    assert not frag[n_w + n_f:].any()
    left = wall[~(frag | drop)[:n_w]]  # the wall beside the frame (its columns) goes with it, not beside the cabinet
    assert ((left[:, 1] > 1.44) & (left[:, 1] < 2.16) & (left[:, 2] < 0.96)).all()
    assert (pts[n_w + n_f:n_w + n_f + n_c, 0] <= 0.08).mean() > 0.1  # the cabinet's part within the zone


def test_wall_fragments_hold_on_one_hop_only():
    """Two shallow patches (3-6 cm in front of the wall) in a row beside a cabinet, 7 cm apart: the
    first lies within ``attach`` (10 cm) of the cabinet and stays with it, the second is 7 cm from
    the first only (no chain through shallow pieces) and is a fragment."""
    rng = np.random.default_rng(10)
    wall = _wall(rng, 10000, noise=0.003)
    cabinet = _box([0.0, 1.5, 0.0], [0.5, 2.1, 0.9], rng)
    near = np.c_[rng.uniform(0.03, 0.06, 300), rng.uniform(1.3, 1.43, 300), rng.uniform(0.3, 0.5, 300)]
    far = np.c_[rng.uniform(0.03, 0.06, 300), rng.uniform(1.1, 1.23, 300), rng.uniform(0.3, 0.5, 300)]
    pts = np.r_[wall, cabinet, near, far]
    (surface,) = wall_surfaces(pts, [WALL], SURFACE)
    keep = pts[:, 0] > 0.025  # the wall's band gone
    frag = wall_fragments(pts, [WALL], [surface], keep, 0.08, 0.04, 0.1)
    n = len(wall) + len(cabinet)
    assert not frag[:n].any() and not frag[n:n + len(near)].any() and frag[n + len(near):].all()


def test_support_column_rule_keeps_a_desk_at_a_thick_wall():
    """find_support + remove_support with ``wall_columns`` on a room whose wall is
    6 cm thick with a desk against it; the flat band (``wall_columns=False``) cuts the desk's back."""
    rng = np.random.default_rng(4)
    floor = np.c_[rng.uniform(0, 4, 30000), rng.uniform(0, 4, 30000), rng.normal(0, 0.003, 30000)]
    wall = _wall(rng, 12000, width=4.0)
    wall[:, 0] = rng.uniform(-0.06, 0.0, len(wall))
    wall2 = _wall(rng, 12000, width=4.0)[:, [1, 0, 2]]
    desk = _box([0.0, 1.0, 0.7], [0.6, 2.2, 0.75], rng, 8000)
    cloud = PointCloud(np.r_[floor, wall, wall2, desk].astype(np.float64))
    sup = find_support(cloud, SupportConfig(wall_columns=True))
    assert len(sup.wall_surfaces) == len(sup.wall_planes) == 2
    kept = remove_support(cloud, sup).kept_index
    off = len(floor) + len(wall) + len(wall2)
    lost = 1 - np.isin(np.arange(off, off + len(desk)), kept).mean()
    walls_left = kept[(kept >= len(floor)) & (kept < off)]
    assert lost < 0.02 and len(walls_left) < 0.02 * (off - len(floor))
    # what stays of the walls is mostly the strip beside the desk top (the thick wall's normals are noise)
    p = cloud.points[walls_left]
    assert np.mean((np.abs(p[:, 2] - 0.725) < 0.08) & (p[:, 1] > 0.94) & (p[:, 1] < 2.26)) > 0.9
    old = remove_support(cloud, find_support(cloud, SupportConfig(wall_columns=False))).kept_index
    assert 1 - np.isin(np.arange(off, off + len(desk)), old).mean() > lost + 0.02


def test_bad_config():
    with pytest.raises(InputError):
        wall_surface_mask(np.zeros((3, 3)), [WALL], [], SURFACE)
    with pytest.raises(InputError):
        WallBandConfig(min_band=0.0)
    with pytest.raises(InputError):
        WallBandConfig(quantile=1.0)
    with pytest.raises(InputError):
        wall_mask(np.zeros((3, 3)), [WALL], [0.02, 0.03])
