"""The oversize mesh fallback of the segment step (``SegmentStepConfig.oversize_mesh_fallback``):
two boxes joined by a thin bridge make one DBSCAN cluster too large for one object; the mesh
segmentation of that cluster's vertices only splits it, DBSCAN's other instance is kept as it is."""
from dataclasses import replace

import numpy as np

from scan2cad_jrd.frontend.process import IDENTITY_FRAME, ScanMesh, SegmentStepConfig, segment_step
from scan2cad_jrd.frontend.segment import SegmentConfig, segment_instances
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.voxel_meshes import box_union_mesh

V = 0.05
FLOOR = ((-0.1, -0.1, -0.1), (3.5, 3.0, 0.0))
A = ((0.5, 0.5, 0.0), (1.3, 1.1, 0.8))
B = ((1.5, 0.5, 0.0), (2.3, 1.1, 0.8))
BRIDGE = ((1.3, 0.75, 0.4), (1.5, 0.85, 0.45))  # 20 cm long, 5 cm thick: A and B touch through it
C = ((0.5, 2.0, 0.0), (1.0, 2.4, 0.5))  # 0.9 m away from A
CLUSTER = SegmentConfig(max_size=1.5)  # A + bridge + B span 1.8 m


def _room():
    """The room's connected surface mesh seen from inside (no floor underside) and the cloud the
    segment step gets: the vertices off the floor (the support stage's removal), shuffled."""
    v, f = box_union_mesh([FLOOR, A, B, BRIDGE, C], V)
    f = f[v[f].mean(axis=1)[:, 2] > -1e-9]
    kept = np.flatnonzero((v[:, 2] > 0.01) & np.isin(np.arange(len(v)), f))
    kept = np.random.default_rng(0).permutation(kept)
    return v, f, kept


def _masks(v, kept, instances):
    out = []
    for inst in instances:
        m = np.zeros(len(v), bool)
        m[kept[inst]] = True
        out.append(m)
    return out


def _inside(v, box):
    return np.all((v >= np.array(box[0]) - 1e-9) & (v <= np.array(box[1]) + 1e-9), axis=1) & (v[:, 2] > 0.01)


def _iou(a, b):
    return float(np.sum(a & b) / np.sum(a | b))


def test_fallback_is_the_default():
    assert SegmentStepConfig().oversize_mesh_fallback


def test_fallback_splits_the_oversized_cluster_and_keeps_the_separate_object():
    v, f, kept = _room()
    cloud, mesh = PointCloud(v[kept]), ScanMesh(v, f, None, kept)
    off = segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(cluster=CLUSTER, oversize_mesh_fallback=False), mesh)
    # DBSCAN alone: A, the bridge and B are one 1.8 m cluster, dropped; only C is left
    assert off.method == "dbscan" and len(off.instances) == 1 and len(off.result.oversized) == 1
    assert any("too large" in w for w in off.warnings)
    (c_only,) = _masks(v, kept, off.instances)
    assert _iou(c_only, _inside(v, C)) > 0.99
    on = segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(cluster=CLUSTER, oversize_mesh_fallback=True), mesh)
    assert on.method == "dbscan+mesh" and len(on.instances) == 3
    # C is DBSCAN's instance, point for point
    assert sum(np.array_equal(i, off.instances[0]) for i in on.instances) == 1
    masks = _masks(v, kept, on.instances)
    for box in (A, B, C):
        assert max(_iou(m, _inside(v, box)) for m in masks) > 0.95
    # the mesh objects hold only the oversized cluster's points, none of C's, and overlap nothing
    assert sum(int(m.sum()) for m in masks) == int(np.any(masks, axis=0).sum())
    (over,) = on.result.oversized
    held = np.concatenate([i for i in on.instances if not np.array_equal(i, off.instances[0])])
    assert np.all(np.isin(held, over))
    assert on.result.ids == [0, 1, 2] and np.all(on.result.labels[on.instances[1]] == 1)


def test_fallback_needs_the_triangles():
    # a point cloud (no ScanMesh) with an oversized cluster: exactly DBSCAN's result, as before
    v, _, kept = _room()
    cloud = PointCloud(v[kept])
    on = segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(cluster=CLUSTER, oversize_mesh_fallback=True))
    off = segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(cluster=CLUSTER, oversize_mesh_fallback=False))
    ref = segment_instances(on.cloud, CLUSTER)
    assert on.method == off.method == "dbscan" and len(on.result.oversized) == 1
    for step in (on, off):
        assert len(step.instances) == len(ref.instances) == 1
        assert all(np.array_equal(a, b) for a, b in zip(step.instances, ref.instances))
        np.testing.assert_array_equal(step.result.labels, ref.labels)
        assert step.warnings == ref.warnings


def test_fallback_changes_nothing_without_an_oversized_cluster():
    # the same mesh with a size limit the joined pair fits in: no fallback, DBSCAN's instances
    v, f, kept = _room()
    cfg = SegmentStepConfig(cluster=replace(CLUSTER, max_size=3.5), oversize_mesh_fallback=False)  # nothing
    # is oversized at 3.5 m
    mesh = ScanMesh(v, f, None, kept)
    on = segment_step(PointCloud(v[kept]), IDENTITY_FRAME, replace(cfg, oversize_mesh_fallback=True), mesh)
    off = segment_step(PointCloud(v[kept]), IDENTITY_FRAME, cfg, mesh)
    assert not off.result.oversized and on.method == "dbscan"
    assert len(on.instances) == len(off.instances)
    assert all(np.array_equal(a, b) for a, b in zip(on.instances, off.instances))
