"""Instance segmentation on generated rooms; the split pass for touching objects; given labels."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.denoise import DenoiseConfig, denoise, voxel_representatives, voxel_size_for_target
from scan2cad_jrd.frontend.segment import (
    SegmentConfig,
    find_surface_height,
    instances_from_attribute,
    instances_from_clouds,
    instances_from_folder,
    is_back_of,
    is_wall_strip,
    median_spacing,
    merge_enclosed,
    sampled_median_spacing,
    segment_instances,
    split_cluster,
    split_oversized,
)
from scan2cad_jrd.frontend.support import find_support, remove_support
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.box_rooms import chair_boxes, instance_iou, make_room, sample_boxes, table_boxes


def _objects_only(seed, **kw):
    cloud, _ = make_room(seed, density=2500, **kw)
    cloud = denoise(cloud, DenoiseConfig(voxel_size=0.02)).cloud
    sup = find_support(cloud)
    return remove_support(cloud, sup).cloud.transformed(sup.gravity_from_input)


def _recall(seg, truth, thr=0.5):
    iou = instance_iou(seg.instances, truth)
    return float(np.mean(iou.max(1) >= thr)) if iou.size else 0.0


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_recall_on_rooms_with_separate_objects(seed):
    cloud = _objects_only(seed, n_objects=6)
    seg = segment_instances(cloud)
    truth = cloud.attributes["instance"]
    assert _recall(seg, truth) >= 0.9
    # Precision too: every found instance is mostly one object.
    iou = instance_iou(seg.instances, truth)
    assert np.mean(iou.max(0) >= 0.5) >= 0.9
    assert len(seg.labels) == len(cloud)
    for i, idx in enumerate(seg.instances):
        assert np.all(seg.labels[idx] == i)
    assert np.sum(seg.labels >= 0) == sum(len(i) for i in seg.instances)


def test_split_separates_a_chair_pushed_under_a_table():
    cloud = _objects_only(24, n_objects=0, touching=True)
    truth = cloud.attributes["instance"]
    merged = segment_instances(cloud, SegmentConfig(split=False))
    assert _recall(merged, truth) < 1.0  # without the split, table and chair are one cluster
    seg = segment_instances(cloud)
    assert seg.n_split >= 1
    iou = instance_iou(seg.instances, truth)
    assert np.all(iou.max(1) >= 0.8), iou


def test_lone_chair_is_not_split():
    rng = np.random.default_rng(3)
    pts = sample_boxes(chair_boxes(1.0, 1.0), 8000.0, rng)
    assert find_surface_height(pts[:, 2], pts[:, :2], SegmentConfig()) is None
    assert len(split_cluster(pts, SegmentConfig())) == 1
    seg = segment_instances(PointCloud(pts))
    assert len(seg) == 1 and seg.n_split == 0


def test_size_filters_and_warnings():
    rng = np.random.default_rng(4)
    big = np.c_[rng.random((20000, 2)) * [8.0, 0.3], rng.random(20000) * 0.5]
    seg = segment_instances(PointCloud(big))
    assert len(seg) == 0 and any("max_size" in w for w in seg.warnings)
    empty = segment_instances(PointCloud(np.zeros((0, 3))))
    assert len(empty) == 0 and empty.warnings


def _two_tables_and_a_strip():
    """Two tables 3.8 m apart end to end, linked by a 2-row strip of points 3 cm apart (a wall
    remnant): connected at eps 8 cm, not at 0.7 x 8 cm. Returns points and (N,) truth (strip -1)."""
    rng = np.random.default_rng(21)
    a = sample_boxes(table_boxes(0.6, 0.5, w=1.2, d=0.8), 8000.0, rng)
    b = sample_boxes(table_boxes(3.2, 0.5, w=1.2, d=0.8), 8000.0, rng)
    x = np.arange(1.23, 2.6, 0.03)
    strip = np.r_[np.c_[x, np.full_like(x, 0.5), np.full_like(x, 0.73)],
                  np.c_[x, np.full_like(x, 0.53), np.full_like(x, 0.73)]]
    return np.r_[a, b, strip], np.r_[np.zeros(len(a)), np.ones(len(b)), -np.ones(len(strip))].astype(int)


def test_oversized_cluster_is_split_not_dropped():
    pts, truth = _two_tables_and_a_strip()
    cfg = SegmentConfig(eps=0.08, adaptive_eps_factor=0.0, oversize_splits=2)
    pieces = split_oversized(pts, cfg)
    assert len(pieces) == 2
    iou = instance_iou(pieces, truth)
    assert iou.max(axis=0).min() > 0.98
    seg = segment_instances(PointCloud(pts), cfg)
    assert len(seg) == 2 and not any("max_size" in w for w in seg.warnings)
    assert instance_iou(seg.instances, truth).max(axis=0).min() > 0.98
    # without the split the whole thing is one 3.8 m cluster, dropped
    off = segment_instances(PointCloud(pts), SegmentConfig(eps=0.08, adaptive_eps_factor=0.0, oversize_splits=0))
    assert len(off) == 0 and any("max_size" in w for w in off.warnings)
    # ... and reported as the oversized cluster: every point of both tables and the strip
    (over,) = off.oversized
    np.testing.assert_array_equal(over, np.arange(len(pts)))
    assert not seg.oversized


def test_oversized_clusters_of_a_large_cloud_are_propagated_to_every_point():
    pts, _ = _two_tables_and_a_strip()
    rng = np.random.default_rng(3)
    lone = sample_boxes(table_boxes(1.0, 2.5, w=0.8, d=0.6), 8000.0, rng)  # a table 1.2 m away from both
    cloud = PointCloud(np.r_[pts, lone])
    cfg = SegmentConfig(eps=0.08, adaptive_eps_factor=0.0, max_points=5_000)
    seg = segment_instances(cloud, cfg)
    (over,) = seg.oversized
    assert len(seg) == 1 and np.all(seg.labels[over] == -1)
    # slow reference: the points whose nearest representative lies in a dropped oversized cluster
    full = segment_instances(cloud, replace(cfg, max_points=0))
    (over_full,) = full.oversized
    assert len(np.intersect1d(over, over_full)) >= 0.97 * len(over_full)
    assert np.all(over < len(pts))  # none of the lone table's points


def test_split_oversized_leaves_small_clusters_alone():
    rng = np.random.default_rng(5)
    pts = sample_boxes(table_boxes(1.0, 1.0), 8000.0, rng)
    (piece,) = split_oversized(pts, SegmentConfig(oversize_splits=2))
    np.testing.assert_array_equal(piece, np.arange(len(pts)))
    with pytest.raises(InputError):
        SegmentConfig(oversize_shrink=1.0)


def test_given_instance_labels():
    pts = np.random.default_rng(5).random((10, 3))
    lab = np.array([7, 7, -1, 3, 3, 3, -5, 7, 9, 9])
    seg = instances_from_attribute(PointCloud(pts, attributes={"instance": lab}))
    assert seg.ids == [3, 7, 9]
    np.testing.assert_array_equal(seg.instances[0], [3, 4, 5])
    np.testing.assert_array_equal(seg.instances[1], [0, 1, 7])
    np.testing.assert_array_equal(seg.labels, [1, 1, -1, 0, 0, 0, -1, 1, 2, 2])
    with pytest.raises(InputError, match="attribute 'part'"):
        instances_from_attribute(PointCloud(pts), "part")


def test_per_object_clouds_and_folder(tmp_path):
    rng = np.random.default_rng(6)
    parts = [rng.random((n, 3)) + i for i, n in enumerate([30, 50, 20])]
    merged, seg = instances_from_clouds([PointCloud(p) for p in parts])
    assert [len(i) for i in seg.instances] == [30, 50, 20]
    np.testing.assert_array_equal(merged.points[seg.instances[1]], parts[1])
    for i, p in enumerate(parts):
        np.save(tmp_path / f"obj_{i}.npy", p)
    (tmp_path / "notes.txt.bak").write_text("not a cloud")
    merged, seg = instances_from_folder(tmp_path)
    assert len(seg) == 3
    np.testing.assert_allclose(merged.points[seg.instances[2]], parts[2])
    with pytest.raises(InputError, match="no point-cloud files"):
        instances_from_folder(tmp_path, suffixes=[".las"])
    with pytest.raises(InputError, match="not a folder"):
        instances_from_folder(tmp_path / "missing")


# ------------------------------------------------------------------------------ large clouds


def _dense_objects(seed):
    """Objects of a generated room at a density well above the DBSCAN eps (about 1 cm spacing)."""
    cloud, _ = make_room(seed, n_objects=4, density=6000)
    sup = find_support(cloud)
    return remove_support(cloud, sup).cloud.transformed(sup.gravity_from_input)


def test_large_cloud_is_clustered_on_representatives_like_the_full_cloud():
    cloud = _dense_objects(31)
    assert len(cloud) > 20_000
    full = segment_instances(cloud, SegmentConfig(max_points=0))
    fast = segment_instances(cloud, SegmentConfig(max_points=5_000))
    truth = cloud.attributes["instance"]
    assert len(full) == len(fast) >= 3
    # The same instances, point for point up to the boundaries the voxel grid moves.
    iou = instance_iou(fast.instances, full.labels)
    assert np.all(iou.max(1) >= 0.97), iou.max(1)
    assert _recall(fast, truth) == _recall(full, truth)
    # Every point is labelled: the propagated labels cover the cloud, instances match labels.
    assert len(fast.labels) == len(cloud)
    for i, idx in enumerate(fast.instances):
        assert np.all(fast.labels[idx] == i) and np.all(np.diff(idx) > 0)
    assert np.sum(fast.labels >= 0) == sum(len(i) for i in fast.instances)


def test_large_cloud_labels_are_those_of_the_nearest_representative():
    cloud = _dense_objects(32)
    cfg = SegmentConfig(max_points=5_000, adaptive_eps_factor=0)
    seg = segment_instances(cloud, cfg)
    voxel = min(voxel_size_for_target(cloud.points, cfg.max_points), cfg.eps / cfg.min_voxel_ratio)
    reps = voxel_representatives(cloud.points, voxel)
    nearest = reps[cKDTree(cloud.points[reps]).query(cloud.points, k=1)[1]]
    assert np.array_equal(seg.labels, seg.labels[nearest])  # slow reference: label = nearest rep's label


def test_sampled_spacing_estimates_the_median_spacing():
    pts = _dense_objects(33).points
    exact = median_spacing(pts)
    est = sampled_median_spacing(pts, 3000, seed=1)
    assert est == pytest.approx(exact, rel=0.05)
    assert sampled_median_spacing(pts[:10], 3000) == pytest.approx(median_spacing(pts[:10]), rel=1e-12)


def test_max_points_is_validated():
    with pytest.raises(InputError):
        SegmentConfig(max_points=10)
    with pytest.raises(InputError):
        SegmentConfig(min_voxel_ratio=0.5)


def _box_points(lo, hi, n, rng):
    return rng.uniform(lo, hi, (n, 3))


def test_merge_enclosed_joins_a_cut_off_leg_under_its_top():
    """A table top (2000 points) and a leg cut off below it (200 points, 3 cm gap) become one; a
    bin beside the table and a box standing on the top stay their own."""
    rng = np.random.default_rng(0)
    top = _box_points([0, 0, 0.71], [1.2, 0.8, 0.75], 2000, rng)
    leg = _box_points([0.05, 0.05, 0.0], [0.1, 0.1, 0.68], 200, rng)
    bin_ = _box_points([1.27, 0.0, 0.0], [1.57, 0.3, 0.4], 300, rng)  # 7 cm beside the top in X
    box = _box_points([0.5, 0.3, 0.76], [0.7, 0.5, 1.0], 300, rng)  # stands on the top
    pts = np.r_[top, leg, bin_, box]
    offs = np.cumsum([0, len(top), len(leg), len(bin_)])
    inst = [np.arange(o, o + len(a)) for o, a in zip(offs, (top, leg, bin_, box))]
    merged, n = merge_enclosed(pts, inst, SegmentConfig())
    assert n == 1 and len(merged) == 3
    sets = sorted((set(m.tolist()) for m in merged), key=len)
    assert set(inst[0].tolist()) | set(inst[1].tolist()) in sets
    assert set(inst[2].tolist()) in sets and set(inst[3].tolist()) in sets


def test_merge_enclosed_needs_the_gap_and_the_share():
    rng = np.random.default_rng(1)
    top = _box_points([0, 0, 0.71], [1.2, 0.8, 0.75], 2000, rng)
    # 21 cm below the top and 30 cm wide (a bin under the table, not a leg)
    far_box = _box_points([0.05, 0.05, 0.0], [0.35, 0.35, 0.5], 200, rng)
    pts = np.r_[top, far_box]
    inst = [np.arange(2000), np.arange(2000, 2200)]
    assert merge_enclosed(pts, inst, SegmentConfig())[1] == 0
    assert merge_enclosed(pts, inst, SegmentConfig(enclosed_gap=0.25))[1] == 1
    # a piece more than enclosed_share of the other's size is an object of its own
    assert merge_enclosed(pts, inst, SegmentConfig(enclosed_gap=0.25, enclosed_share=0.05))[1] == 0
    assert merge_enclosed(pts, inst, SegmentConfig(enclosed_share=0.0)) == (inst, 0)
    with pytest.raises(InputError):
        SegmentConfig(enclosed_share=1.0)


def test_wall_strip_is_recognised_at_any_heading():
    """A 6 cm x 2 m strip 35 cm high is wall residue at any heading; a 40 cm deep bench of the same
    length, a tall thin panel (a display on its stand reaches higher) and a short strip are not."""
    rng = np.random.default_rng(2)
    cfg = SegmentConfig()
    strip = _box_points([0, 0, 0], [2.0, 0.06, 0.35], 2000, rng)
    for deg in (0, 30, 90, 135):
        a = np.radians(deg)
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        assert is_wall_strip(strip @ rot.T, cfg)
    assert not is_wall_strip(_box_points([0, 0, 0], [2.0, 0.4, 0.45], 2000, rng), cfg)
    assert not is_wall_strip(_box_points([0, 0, 0.1], [1.2, 0.06, 0.9], 2000, rng), cfg)
    assert not is_wall_strip(_box_points([0, 0, 0], [0.4, 0.06, 0.35], 2000, rng), cfg)
    assert not is_wall_strip(strip, SegmentConfig(strip_min_length=0.0))


def _turned(pts, deg, about=(0.0, 0.0)):
    a = np.radians(deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    c = np.array([about[0], about[1], 0.0])
    return (pts - c) @ rot.T + c


def _high_chair(rng, deg=0.0):
    """A 1.25 m high chair (the IKEA AGAM kind): a 45 x 45 cm seat at 0.73 m on four legs and a back
    rising from the seat's rear edge, 1 cm apart from it; turned ``deg`` about Z."""
    boxes = [(np.array([-0.225, -0.225, 0.70]), np.array([0.225, 0.225, 0.74])),  # seat
             (np.array([-0.2, -0.225, 0.75]), np.array([0.2, -0.185, 1.25]))]  # back
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = np.array([sx * 0.19, sy * 0.19])
            boxes.append((np.r_[c - 0.02, 0.0], np.r_[c + 0.02, 0.70]))
    return _turned(sample_boxes(boxes, 8000.0, rng), deg)


@pytest.mark.parametrize("deg", [0.0, 35.0])
def test_a_chair_with_a_tall_back_is_one_instance(deg):
    """The back rises from the seat's edge across its width: the chair's own back, not an object
    standing on the seat (before: split at the seat, the back an object of its own)."""
    pts = _high_chair(np.random.default_rng(7), deg)
    assert find_surface_height(pts[:, 2], pts[:, :2], SegmentConfig()) == pytest.approx(0.74, abs=0.02)
    assert len(split_cluster(pts, SegmentConfig())) == 1
    seg = segment_instances(PointCloud(pts))
    assert len(seg) == 1 and len(seg.instances[0]) >= 0.99 * len(pts)
    # the back rule alone keeps it (the legs' frame also surrounds the seat: the surround rule);
    # both off, the old behaviour: the back (with the legs) is split off the seat
    assert len(split_cluster(pts, SegmentConfig(surround_share=0.0))) == 1
    assert len(split_cluster(pts, SegmentConfig(back_min_span=0.0, surround_share=0.0))) == 2


def test_is_back_of_needs_the_width_and_the_edge():
    rng = np.random.default_rng(8)
    surface = rng.uniform([0, 0], [1.2, 0.8], (3000, 2))
    cfg = SegmentConfig()
    back = rng.uniform([0.05, 0.74], [1.15, 0.8], (500, 2))  # along the rear edge, 92 % of the width
    monitor = rng.uniform([0.3, 0.6], [0.85, 0.66], (500, 2))  # at the rear, 46 % of the width
    runner = rng.uniform([0.05, 0.35], [1.15, 0.45], (500, 2))  # full width, in the middle
    assert is_back_of(back, surface, cfg)
    assert not is_back_of(monitor, surface, cfg)
    assert not is_back_of(runner, surface, cfg)
    assert not is_back_of(back, surface, SegmentConfig(back_min_span=0.0))


def _bookcase(rng):
    """A 0.9 x 0.35 x 1.8 m open bookcase seen from the front: two side panels (seen obliquely,
    sparse), shelf boards at 0.9 and 1.6 m, its top not seen, and books on the 1.6 m board; turned
    20 degrees about Z."""
    sides = [(np.array([0.0, 0.0, 0.0]), np.array([0.02, 0.35, 1.8])),
             (np.array([0.88, 0.0, 0.0]), np.array([0.9, 0.35, 1.8]))]
    boards = [(np.array([0.02, 0.0, z - 0.02]), np.array([0.88, 0.35, z])) for z in (0.9, 1.6)]
    books = [(np.array([0.1, 0.1, 1.6]), np.array([0.4, 0.3, 1.8]))]
    pts = np.r_[sample_boxes(sides, 2000.0, rng), sample_boxes(boards + books, 8000.0, rng)]
    return _turned(pts, 20.0, (0.45, 0.17))


def test_a_bookcase_with_shelf_boards_is_not_split():
    """The highest seen surface is a shelf board between the side panels: a board inside the
    bookcase's frame, not a free top (before: the bookcase was split off its board)."""
    pts = _bookcase(np.random.default_rng(9))
    assert find_surface_height(pts[:, 2], pts[:, :2], SegmentConfig()) == pytest.approx(1.6, abs=0.03)
    assert len(split_cluster(pts, SegmentConfig())) == 1
    assert len(split_cluster(pts, SegmentConfig(surround_share=0.0))) >= 2
    assert len(segment_instances(PointCloud(pts))) == 1


def test_a_table_with_gaps_under_its_top_is_one_instance():
    """A leg 10 cm below the top (a single view sees the top's upper face and the leg, not the
    joint) and a leg's foot seen alone 50 cm below it are the table's; a bin under the table
    (wider than a leg) stays an object (before: the leg and the foot objects of their own)."""
    rng = np.random.default_rng(10)
    top = (np.array([0.0, 0.0, 0.71]), np.array([1.2, 0.8, 0.75]))
    legs = [(np.array([x, y, 0.0]), np.array([x + 0.06, y + 0.06, 0.71])) for x, y in ((0.03, 0.03), (1.11, 0.03))]
    legs.append((np.array([0.03, 0.71, 0.0]), np.array([0.09, 0.77, 0.61])))  # 10 cm below the top
    legs.append((np.array([1.11, 0.71, 0.0]), np.array([1.17, 0.77, 0.2])))  # its foot only
    table = _turned(sample_boxes([top] + legs, 8000.0, rng), 30.0)
    bin_ = sample_boxes([(np.array([0.45, 0.25, 0.0]), np.array([0.75, 0.55, 0.45]))], 8000.0, rng)
    pts = np.r_[table, _turned(bin_, 30.0)]
    truth = np.r_[np.zeros(len(table), int), np.ones(len(bin_), int)]
    seg = segment_instances(PointCloud(pts))
    assert len(seg) == 2, [len(i) for i in seg.instances]
    assert instance_iou(seg.instances, truth).max(axis=0).min() > 0.99
    assert len(segment_instances(PointCloud(pts), SegmentConfig(leg_gap=0.0))) == 4


def test_a_mug_on_a_table_and_a_monitor_at_its_edge_still_split():
    rng = np.random.default_rng(11)
    table = sample_boxes(table_boxes(0.6, 0.4), 8000.0, rng)
    mug = sample_boxes([(np.array([0.3, 0.3, 0.75]), np.array([0.38, 0.38, 0.85]))], 8000.0, rng)
    monitor = sample_boxes([(np.array([0.5, 0.68, 0.75]), np.array([1.05, 0.72, 1.1]))], 8000.0, rng)
    pts = _turned(np.r_[table, mug, monitor], 25.0)
    truth = np.r_[np.zeros(len(table), int), np.ones(len(mug), int), np.full(len(monitor), 2)]
    seg = segment_instances(PointCloud(pts))
    assert len(seg) == 3
    # the mug's and the monitor's bottoms lie in the top's band and stay with the table
    assert instance_iou(seg.instances, truth).max(axis=0).min() > 0.8
