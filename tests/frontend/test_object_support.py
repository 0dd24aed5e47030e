"""What each object stands on (frontend/object_support.py) and snapping a fitted result onto it."""
import numpy as np
import pytest

from scan2cad_jrd.testing.box_rooms import sample_boxes, table_boxes
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.floor import FloorSurface
from scan2cad_jrd.frontend.object_support import (
    SupportSurfaces,
    SupportTop,
    object_support,
    result_bottom,
    snap_to_support,
    support_surfaces,
)
from scan2cad_jrd.frontend.support import SupportConfig, find_support, remove_support, rotation_between
from scan2cad_jrd.structures import ObjectResult, PointCloud


def _box(lo, hi, density=20000.0, seed=0):
    return sample_boxes([(np.asarray(lo, float), np.asarray(hi, float))], density, np.random.default_rng(seed))


def _surfaces():
    level = np.full((8, 8), 0.01)  # the floor 1 cm up here (warp)
    floor = FloorSurface(np.zeros(2), 0.5, level, np.full((8, 8), 0.02), 0.02)
    top = SupportTop.from_points(np.c_[np.random.default_rng(1).random((3000, 2)) * [1.2, 0.8] + [1.0, 1.0],
                                       np.full(3000, 0.75)], cell=0.1)
    return SupportSurfaces(floor, "floor", (top,))


def test_objects_on_the_floor_and_on_a_table():
    s = _surfaces()
    chair = _box([2.8, 2.8, 0.012], [3.3, 3.3, 0.9])
    fifth = np.sort(chair[:, 2])[4]  # the bottom: the 5th lowest point
    got = object_support(chair, s)
    assert got.kind == "floor" and got.z == pytest.approx(0.01) and got.gap == pytest.approx(fifth - 0.01, abs=1e-12)
    assert 0.002 <= got.gap < 0.01
    mug = _box([1.4, 1.3, 0.752], [1.5, 1.4, 0.85])
    got = object_support(mug, s)
    assert got.kind == "table" and got.z == pytest.approx(0.75) and 0.002 <= got.gap < 0.01
    # four stray points below do not count (the bottom is then the chair's lowest point)
    stray = np.r_[chair, [[3.0, 3.0, -0.2]] * 4]
    assert object_support(stray, s).gap == pytest.approx(chair[:, 2].min() - 0.01, abs=1e-12)
    assert object_support(stray, s, bottom_rank=1).gap == pytest.approx(-0.21, abs=1e-9)
    # the table itself (bottom at the floor) and a table top that lost its legs stand on the floor
    table = _box([1.0, 1.0, 0.69], [2.2, 1.8, 0.75])
    got = object_support(table, s)
    assert got.kind == "floor" and got.gap == pytest.approx(0.68, abs=0.002)
    # a box beside the table at table height does not stand on it
    shelf = _box([3.0, 3.0, 0.76], [3.2, 3.2, 0.9])
    assert object_support(shelf, s).kind == "floor"


def test_no_floor_and_table_top_scans():
    top_only = SupportSurfaces(None, "none", ())
    got = object_support(_box([0, 0, 0], [1, 1, 1]), top_only)
    assert got.kind == "none" and np.isnan(got.z) and np.isnan(got.gap)
    tabletop = SupportSurfaces(FloorSurface.flat(0.02), "table", ())
    assert object_support(_box([0, 0, 0.001], [0.1, 0.1, 0.1]), tabletop).kind == "table"
    with pytest.raises(InputError, match="at least one point"):
        object_support(np.zeros((0, 3)), top_only)


def test_surfaces_json_round_trip():
    s = _surfaces()
    t = SupportSurfaces.from_json(s.to_json())
    assert t.floor_kind == "floor" and len(t.tops) == 1 and t.tops[0].z == pytest.approx(0.75)
    np.testing.assert_array_equal(t.tops[0].cells, s.tops[0].cells)
    xy = np.random.default_rng(2).random((200, 2)) * 4
    np.testing.assert_array_equal(t.tops[0].covers(xy), s.tops[0].covers(xy))
    with pytest.raises(ValueError, match="floor_kind"):
        SupportSurfaces.from_json({**s.to_json(), "floor_kind": "sofa"})


def test_support_top_covers_its_cells_and_their_neighbours():
    t = SupportTop(0.7, np.zeros(2), 0.1, np.array([[0, 0], [5, 5]]))
    xy = np.array([[0.05, 0.05], [0.15, 0.15], [0.25, 0.05], [0.55, 0.55], [-0.05, -0.05], [-0.15, 0.0],
                   [3.0, 3.0], [0.65, 0.65], [0.75, 0.5]])
    np.testing.assert_array_equal(t.covers(xy), [True, True, False, True, True, False, False, True, False])


def test_a_room_with_a_table_end_to_end():
    """find_support's table plane becomes a top; the box on the table stands on it, the table on the floor."""
    rng = np.random.default_rng(4)
    floor = np.c_[rng.random((60000, 2)) * [5.0, 4.0], rng.normal(0, 0.003, 60000)]
    table = sample_boxes(table_boxes(2.5, 2.0), 6000.0, rng)
    box = sample_boxes([(np.array([2.3, 1.9, 0.75]), np.array([2.5, 2.1, 0.95]))], 6000.0, rng)
    pts = np.concatenate([floor, table, box]) + rng.normal(0, 0.002, (len(floor) + len(table) + len(box), 3))
    lab = np.r_[np.full(len(floor), -1), np.zeros(len(table), int), np.ones(len(box), int)]
    cloud = PointCloud(pts, attributes={"instance": lab})
    res = find_support(cloud, SupportConfig(up_hint="+z"))  # the defaults keep the feet (keep_columns)
    assert len(res.table_planes) >= 1
    surfaces = support_surfaces(res, cloud.points)
    off = remove_support(cloud, res)
    g = off.cloud.transformed(res.gravity_from_input)
    kept = off.cloud.attributes["instance"]
    on_table = object_support(g.points[kept == 1], surfaces)
    assert on_table.kind == "table" and on_table.z == pytest.approx(0.75, abs=0.01) and on_table.gap < 0.03
    on_floor = object_support(g.points[kept == 0], surfaces)
    assert on_floor.kind == "floor" and abs(on_floor.z) < 0.005 and on_floor.gap < 0.005  # its feet were kept


# ------------------------------------------------------------------------------------------- snapping


def _result(world_from_object):
    parts = np.array([[0.0, 0.0, 0.1, 0.3, 0.3, 0.1], [0.0, 0.2, 0.5, 0.3, 0.05, 0.3]])
    return ObjectResult("src", parts, world_from_object, "chair", {"chamfer": 0.01}, ["b"])


def _tilted_gravity():
    m = np.eye(4)
    m[:3, :3] = rotation_between([0.1, -0.2, 1.0], [0.0, 0.0, 1.0])
    m[:3, 3] = [0.3, -1.0, 0.25]
    return m


def test_snap_moves_the_bottom_onto_the_support_along_gravity():
    g = _tilted_gravity()
    w = np.eye(4)
    w[:3, :3] = 1.7 * np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ g[:3, :3]  # scale, yaw, tilt
    w[:3, 3] = [1.0, 2.0, 0.4]
    r = _result(w)
    bottom = result_bottom(r, g)
    snapped = snap_to_support(r, bottom - 0.04, 0.05, g)  # floating 4 cm: moved down
    assert result_bottom(snapped, g) == pytest.approx(bottom - 0.04, abs=1e-9)
    # only the height in the gravity frame changed: the same similarity, shifted along up
    shift = snapped.world_from_object[:3, 3] - w[:3, 3]
    up_in_world = np.linalg.inv(g)[:3, :3] @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(shift, -0.04 * up_in_world, atol=1e-9)
    np.testing.assert_allclose(snapped.world_from_object[:3, :3], w[:3, :3])
    np.testing.assert_allclose(r.world_from_object, w)  # the input is untouched
    assert snapped.fit == r.fit and snapped.runners_up == r.runners_up and snapped.source_id == "src"
    sunk = snap_to_support(r, bottom + 0.03, 0.05, g)  # sunk 3 cm into the floor: moved up
    assert result_bottom(sunk, g) == pytest.approx(bottom + 0.03, abs=1e-9)


def test_snap_leaves_what_the_scan_puts_elsewhere():
    r = _result(np.eye(4))
    bottom = result_bottom(r)
    assert bottom == pytest.approx(0.0)
    assert snap_to_support(r, -0.5, 0.1) is r  # a wall cabinet 50 cm above the floor stays
    assert snap_to_support(r, float("nan"), 0.1) is r
    with pytest.raises(InputError, match="tolerance"):
        snap_to_support(r, 0.0, -1.0)
    with pytest.raises(InputError, match="ObjectResult"):
        snap_to_support("chair", 0.0, 0.1)


def test_snap_with_mesh_vertices():
    r = _result(np.eye(4))
    verts = np.array([[0.0, 0.0, 0.05], [0.1, 0.1, 0.6]])  # the mesh starts above the boxes' bottom
    assert result_bottom(r, points_canonical=verts) == pytest.approx(0.05)
    snapped = snap_to_support(r, 0.0, 0.1, points_canonical=verts)
    assert result_bottom(snapped, points_canonical=verts) == pytest.approx(0.0, abs=1e-12)
