"""Objects from mesh segments: a table and a box on the floor, the box against a wall, one
connected mesh (the union of their boxes)."""
import numpy as np
import pytest

from scan2cad_jrd.frontend.mesh_objects import MeshObjectConfig, segment_objects
from scan2cad_jrd.frontend.mesh_segments import MeshSegmentConfig, over_segment
from scan2cad_jrd.frontend.process import IDENTITY_FRAME, ScanMesh, SegmentStepConfig, segment_step
from scan2cad_jrd.frontend.segment import SegmentConfig
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.voxel_meshes import box_union_mesh

V = 0.05
FLOOR = ((-0.1, -0.1, -0.1), (3.0, 2.5, 0.0))
WALL = ((-0.1, 2.5, -0.1), (3.0, 2.6, 1.5))
TOP = ((0.5, 0.5, 0.7), (1.5, 1.1, 0.75))
LEGS = [((x, y, 0.0), (x + V, y + V, 0.7)) for x in (0.55, 1.4) for y in (0.55, 1.0)]  # inset: not coplanar with the top
BOX = ((2.0, 2.1, 0.0), (2.4, 2.5, 0.4))


def _scene():
    v, f = box_union_mesh([FLOOR, WALL, TOP, *LEGS, BOX], V)
    # a scan sees the room from inside: no floor underside, no wall back or outer edges
    c = v[f].mean(axis=1)
    e = 1e-9
    f = f[(c[:, 2] > -e) & (c[:, 1] < 2.6 - e) & (c[:, 0] > -0.1 + e) & (c[:, 0] < 3.0 - e) & (c[:, 1] > -0.1 + e)]
    table = np.all((v >= np.array(TOP[0]) - 1e-9) & (v <= np.array(TOP[1]) + 1e-9), axis=1)
    for lo, hi in LEGS:
        table |= np.all((v >= np.array(lo) - 1e-9) & (v <= np.array(hi) + 1e-9), axis=1) & (v[:, 2] > 1e-9)
    box = np.all((v >= np.array(BOX[0]) - 1e-9) & (v <= np.array(BOX[1]) + 1e-9), axis=1) & (v[:, 2] > 1e-9) \
        & (v[:, 1] < 2.5 - 1e-9)
    return v, f, table, box


def _ideal_removal(v):
    return (v[:, 2] <= 0.01) | (v[:, 1] >= 2.49)


def _iou(a, b):
    return np.sum(a & b) / np.sum(a | b)


def test_table_and_box_come_out_as_two_objects():
    v, f, table, box = _scene()
    objs = segment_objects(v, over_segment(v, f), _ideal_removal(v))
    assert len(objs.instances) == 2
    masks = []
    for inst in objs.instances:
        m = np.zeros(len(v), bool)
        m[inst] = True
        masks.append(m)
    best_table = max(_iou(m, table) for m in masks)
    best_box = max(_iou(m, box & ~_ideal_removal(v)) for m in masks)
    assert best_table > 0.9 and best_box > 0.9
    assert objs.room_segments.sum() >= 2  # floor and wall (at least)


def test_without_merging_the_table_falls_apart():
    # the legs meet the top's underside at a concave seam: with no small-segment absorption and no
    # region-level rules (rounds = 0), only the resting rule joins them
    v, f, table, _ = _scene()
    segs = over_segment(v, f, config=MeshSegmentConfig(min_triangles=1))
    on = segment_objects(v, segs, _ideal_removal(v))
    assert any(v[i, 2].min() < 0.1 and v[i, 2].max() > 0.74 for i in on.instances)
    objs = segment_objects(v, segs, _ideal_removal(v), MeshObjectConfig(rest_tolerance=-1.0, rounds=0))
    assert not any(v[i, 2].min() < 0.1 and v[i, 2].max() > 0.74 for i in objs.instances)  # top and legs apart


def test_size_limit_blocks_merges():
    v, f, _, _ = _scene()
    objs = segment_objects(v, over_segment(v, f), _ideal_removal(v), limits=SegmentConfig(max_size=0.5))
    sizes = [np.ptp(v[i], axis=0).max() for i in objs.instances]
    assert all(s <= 0.5 + 1e-9 for s in sizes)
    assert not any(np.ptp(v[i], axis=0).max() > 0.9 for i in objs.instances)  # no whole table top


def test_segment_step_maps_mesh_objects_to_the_cloud():
    # the step sees only the kept points (a subset, shuffled); its instances index that cloud
    v, f, table, box = _scene()
    kept = np.random.default_rng(0).permutation(np.flatnonzero(~_ideal_removal(v)))
    step = segment_step(PointCloud(v[kept]), IDENTITY_FRAME, SegmentStepConfig(mesh_segmentation=True),
                        ScanMesh(v, f, None, kept))
    assert step.method == "mesh" and len(step.instances) == 2
    found = []
    for inst in step.instances:
        m = np.zeros(len(v), bool)
        m[kept[inst]] = True
        found.append(m)
    assert max(_iou(m, table) for m in found) > 0.9
    assert max(_iou(m, box & ~_ideal_removal(v)) for m in found) > 0.9
    # off: the same call clusters the points (DBSCAN)
    assert segment_step(PointCloud(v[kept]), IDENTITY_FRAME, SegmentStepConfig(), ScanMesh(v, f, None, kept)).method \
        == "dbscan"


def test_mismatched_inputs_raise():
    v, f, _, _ = _scene()
    with pytest.raises(ValueError):
        segment_objects(v, over_segment(v, f), np.zeros(3, bool))
