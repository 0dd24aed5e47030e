"""The robust floor (frontend/floor.py): known answers, fast code against slow references, and rooms
with a thick, tilted, warped floor and furniture that hugs it (star base, pedestal)."""
import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.floor import (
    FloorConfig,
    FloorSurface,
    cell_levels,
    fit_floor_plane,
    floor_mask,
    floor_surface,
    open_levels,
    robust_plane,
)
from scan2cad_jrd.frontend.support import SupportConfig, find_support, support_mask
from scan2cad_jrd.synth.floor_rooms import OBJECT_NAMES, FloorRoomConfig, floor_room

BEFORE = SupportConfig(up_hint="+z", robust_floor=False, keep_columns=False)
# the robust floor with the column rule (the defaults, see SupportConfig.keep_columns)
AFTER = SupportConfig(up_hint="+z", keep_columns=True)
DEFAULT = SupportConfig(up_hint="+z")


def _deg(a, b):
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), -1.0, 1.0))))


# ------------------------------------------------------------------------------------ building blocks


def test_cell_levels_match_a_per_cell_loop():
    rng = np.random.default_rng(0)
    xy = rng.random((5000, 2)) * [2.0, 1.5]
    h = rng.normal(0, 0.01, 5000) + np.where(rng.random(5000) < 0.3, rng.uniform(0.0, 0.5, 5000), 0.0)
    cfg = FloorConfig(cell=0.25, max_thickness=0.05)
    lv = cell_levels(xy, h, np.zeros(2), cfg)
    ij = np.floor(xy / 0.25).astype(int)
    for (i, j), level, depth, count in zip(lv.ij, lv.level, lv.depth, lv.count):
        hc = np.sort(h[(ij[:, 0] == i) & (ij[:, 1] == j)])
        p_lo = hc[int(0.05 * (len(hc) - 1))]
        layer = hc[hc <= p_lo + 0.05]
        assert count == len(layer)
        assert level == pytest.approx(np.median(layer), abs=1e-12)
        below = (len(layer) - 1) // 2
        assert depth == pytest.approx(level - layer[int(0.025 * below)], abs=1e-12)


def test_robust_plane_ignores_raised_cells_and_obeys_its_prior():
    rng = np.random.default_rng(1)
    xy = rng.random((400, 2)) * 6.0
    z = 0.01 * xy[:, 0] - 0.005 * xy[:, 1] + 0.02 + rng.normal(0, 0.002, 400)
    z[:60] += rng.uniform(0.05, 0.3, 60)  # cells whose "floor" is a piece of furniture
    p = robust_plane(xy, z)
    assert p.slope_x == pytest.approx(0.01, abs=5e-4) and p.slope_y == pytest.approx(-0.005, abs=5e-4)
    assert p.offset == pytest.approx(0.02, abs=2e-3)
    assert not p.inliers[:60].any() and p.inliers[60:].mean() > 0.95
    # a tight prior on flat slopes wins; fit_tilt=False keeps the prior's slopes exactly
    tight = robust_plane(xy, z, prior_slopes=(0.0, 0.0), prior_sigma=1e-5)
    assert abs(tight.slope_x) < 1e-3 and abs(tight.slope_y) < 1e-3
    fixed = robust_plane(xy, z, prior_slopes=(0.002, 0.0), fit_tilt=False)
    assert (fixed.slope_x, fixed.slope_y) == (0.002, 0.0)


def test_fit_floor_plane_recovers_a_tilt():
    rng = np.random.default_rng(2)
    xy = rng.random((40000, 2)) * [6.0, 5.0]
    a, b = np.tan(np.radians(1.2)), -np.tan(np.radians(0.7))
    floor = np.c_[xy, a * xy[:, 0] + b * xy[:, 1] + rng.uniform(-0.02, 0.02, 40000)]
    boxes = np.c_[rng.random((8000, 2)) * [1.0, 1.0] + 2.0, rng.uniform(0.0, 0.8, 8000)]
    plane = fit_floor_plane(np.concatenate([floor, boxes]))
    assert plane.slope_x == pytest.approx(a, abs=2e-4) and plane.slope_y == pytest.approx(b, abs=2e-4)
    assert fit_floor_plane(np.c_[xy[:5], np.full(5, 1.0)]) is None  # nothing near the initial plane


def test_open_levels_takes_down_small_raised_patches_only():
    yy, xx = np.mgrid[0:20, 0:20]
    warp = 0.002 * xx  # a broad warp stays
    level = warp.astype(float).copy()
    level[8:10, 8:10] += 0.04  # a pedestal's base disc
    valid = np.ones(level.shape, bool)
    opened = open_levels(level, valid, 1)
    np.testing.assert_allclose(opened[8:10, 8:10], warp[8:10, 8:10], atol=0.0025)
    interior = np.ones(level.shape, bool)
    interior[6:12, 6:12] = False
    np.testing.assert_allclose(opened[interior], level[interior], atol=0.0025)
    assert np.isnan(open_levels(level, ~valid, 1)).all()


def test_floor_surface_json_round_trip_and_flat():
    s = FloorSurface(np.array([0.5, -1.0]), 0.25, np.array([[0.0, 0.01], [0.02, -0.01]]),
                     np.array([[0.02, 0.03], [0.04, 0.05]]), 0.03)
    t = FloorSurface.from_json(s.to_json())
    np.testing.assert_allclose(t.level, s.level)
    np.testing.assert_allclose(t.band, s.band)
    assert t.cell == s.cell and t.default_band == s.default_band
    f = FloorSurface.flat(0.02)
    xy = np.array([[0.0, 0.0], [100.0, -50.0]])
    np.testing.assert_allclose(f.level_at(xy), 0.0)
    np.testing.assert_allclose(f.band_at(xy), 0.02)
    with pytest.raises(ValueError, match="equal 2-D grids"):
        FloorSurface.from_json({**s.to_json(), "band": [[0.1]]})


def test_floor_config_validation():
    with pytest.raises(InputError, match="min_band <= max_band"):
        FloorConfig(min_band=0.05, max_band=0.02)
    with pytest.raises(InputError, match="band_percentile"):
        FloorConfig(band_percentile=100.0)
    with pytest.raises(InputError, match="cell"):
        FloorConfig(cell=0.0)


def test_columns_keep_the_feet_of_a_leg_and_drop_bare_floor():
    """A 4 cm leg standing in a 2 cm-noise floor: its points inside the band are kept, the floor
    more than the column radius away is removed; without columns the leg's foot goes."""
    rng = np.random.default_rng(3)
    xy = rng.random((20000, 2)) * 2.0
    floor = np.c_[xy, rng.uniform(-0.02, 0.02, 20000)]
    k = 3000
    a = rng.uniform(0, 2 * np.pi, k)
    leg = np.c_[1.0 + 0.02 * np.cos(a), 1.0 + 0.02 * np.sin(a), rng.uniform(0.0, 0.5, k)]
    pts = np.concatenate([floor, leg])
    cfg = FloorConfig(min_band=0.02)
    surface = floor_surface(pts, cfg)
    assert np.median(surface.band) == pytest.approx(0.025, abs=0.004)  # 1.25 x 97.5 % of a 2 cm half-slab
    drop = floor_mask(pts, surface, cfg)
    assert not drop[20000:].any()
    far = np.hypot(xy[:, 0] - 1.0, xy[:, 1] - 1.0) > 0.02 + cfg.column_radius
    assert drop[:20000][far].mean() > 0.995
    no_col = floor_mask(pts, surface, FloorConfig(min_band=0.02, columns=False))
    assert no_col[20000:][leg[:, 2] < 0.02].mean() > 0.95


# -------------------------------------------------------------------- rooms with a reconstructed floor


@pytest.fixture(scope="module", params=[0.03, 0.05], ids=["3cm", "5cm"])
def room(request):
    return floor_room(4, FloorRoomConfig(thickness=request.param, tilt_deg=1.0))


def _lost(room, config):
    cloud = room.cloud
    res = find_support(cloud, config)
    drop = support_mask(cloud.points, res)
    inst = cloud.attributes["instance"]
    per = {OBJECT_NAMES[i]: float(np.mean(drop[inst == i])) for i in range(len(OBJECT_NAMES))}
    return res, float(np.mean(drop[inst >= 0])), per, float(np.mean(~drop[inst < 0]))


def test_thick_warped_floor_tilt_and_objects_kept(room):
    res, lost, per, floor_left = _lost(room, AFTER)
    assert _deg(res.up, room.reference_normal()) < 0.3
    assert res.support_kind == "floor" and len(res.wall_planes) == 2
    assert lost < 0.02, per
    assert per["swivel chair"] < 0.02 and per["pedestal table"] < 0.03, per
    assert floor_left < 0.01


def test_the_old_plane_and_band_cut_the_bottoms(room):
    """The flat RANSAC floor with its noise band: the same room loses far more of each object (the
    test above would fail before the robust floor)."""
    _, lost, per, _ = _lost(room, BEFORE)
    assert lost > 0.05
    assert per["pedestal table"] > 0.1


def test_heights_above_the_warped_floor_are_right(room):
    """The gravity frame's floor surface follows the true (warped) surface within a few mm."""
    res = find_support(room.cloud, AFTER)
    g = res.gravity_from_input
    rng = np.random.default_rng(5)
    xy = rng.random((500, 2)) * [5.0, 4.0] + 0.5
    world = np.c_[xy, room.floor_height(xy)]
    pg = world @ g[:3, :3].T + g[:3, 3]
    err = pg[:, 2] - res.floor_surface.level_at(pg[:, :2])
    assert np.median(np.abs(err)) < 0.004 and np.percentile(np.abs(err), 95) < 0.01


def test_default_robust_floor_without_columns_still_beats_the_old_floor(room):
    """The default (robust floor, no column rule) loses far fewer object points than the old flat
    floor, though more than with the column rule."""
    _, lost_default, _, _ = _lost(room, DEFAULT)
    _, lost_before, _, _ = _lost(room, BEFORE)
    _, lost_columns, _, _ = _lost(room, AFTER)
    assert lost_columns <= lost_default < 0.5 * lost_before, (lost_columns, lost_default, lost_before)
