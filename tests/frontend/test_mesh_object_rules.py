"""The region-level merge rules of frontend/mesh_objects.py, on voxel meshes of boxes on a floor:
a known-answer room (two boxes side by side, a base with a cushion on top) and one test per rule."""
import numpy as np
import pytest

from scan2cad_jrd.frontend.mesh_objects import MeshObjectConfig, _Regions, footprint_overlap, segment_objects
from scan2cad_jrd.frontend.mesh_segments import MeshSegmentConfig, over_segment
from scan2cad_jrd.frontend.segment import SegmentConfig
from scan2cad_jrd.testing.voxel_meshes import box_union_mesh

V = 0.05
FLOOR = ((-0.1, -0.1, -0.1), (3.0, 3.0, 0.0))
A = ((0.5, 0.5, 0.0), (1.1, 1.0, 0.6))
B = ((1.1, 0.6, 0.0), (1.6, 1.1, 0.45))  # touches A's side
BASE = ((0.3, 1.6, 0.0), (1.1, 2.2, 0.4))
CUSHION = ((0.4, 1.7, 0.4), (1.0, 2.1, 0.55))
FINE = MeshSegmentConfig(min_triangles=1)


def _mesh(boxes):
    v, f = box_union_mesh([FLOOR, *boxes], V)
    f = f[v[f].mean(axis=1)[:, 2] > -1e-9]  # no floor underside or outer sides
    return v, f


def _inside(v, box):
    lo, hi = np.asarray(box[0]) - 1e-9, np.asarray(box[1]) + 1e-9
    return np.all((v >= lo) & (v <= hi), axis=1) & (v[:, 2] > 0.01)


def _objects(v, f, config=MeshObjectConfig(), seg=FINE):
    objs = segment_objects(v, over_segment(v, f, config=seg), v[:, 2] <= 0.01, config)
    return [set(i.tolist()) for i in objs.instances]


def _split(v, objs, truth_boxes):
    """Per truth object (a list of boxes), the objects holding at least 10 % of its vertices
    (vertices on a face two objects share go to one of them)."""
    out = []
    for boxes in truth_boxes:
        sel = np.zeros(len(v), bool)
        for b in boxes:
            sel |= _inside(v, b)
        ids = set(np.flatnonzero(sel).tolist())
        out.append(sorted(k for k, o in enumerate(objs) if len(o & ids) >= 0.1 * len(ids)))
    return out


def test_known_answer_room_gives_exactly_its_three_objects():
    v, f = _mesh([A, B, BASE, CUSHION])
    objs = _objects(v, f)
    assert len(objs) == 3
    parts = _split(v, objs, [[A], [B], [BASE, CUSHION]])
    assert all(len(p) == 1 for p in parts) and len({p[0] for p in parts}) == 3
    # every object vertex is in its object (vertices on a shared face go to one of the two)
    for (k,), boxes in zip(parts, [[A], [B], [BASE, CUSHION]]):
        sel = np.zeros(len(v), bool)
        for b in boxes:
            sel |= _inside(v, b)
        assert len(objs[k] & set(np.flatnonzero(sel).tolist())) >= 0.9 * sel.sum()


def test_stacked_rule_joins_a_cushion_to_its_base():
    v, f = _mesh([BASE, CUSHION])
    no_rest = MeshObjectConfig(rest_tolerance=-1.0, seam_fraction=2.0, small_points=0)
    assert len(_objects(v, f, no_rest)) == 1  # footprints overlap: stacked
    assert len(_objects(v, f, MeshObjectConfig(rest_tolerance=-1.0, seam_fraction=2.0, small_points=0,
                                               footprint_overlap=2.0))) >= 2


def test_side_by_side_floor_objects_never_merge():
    v, f = _mesh([A, B])
    assert len(_objects(v, f)) == 2
    # without the refusal (no region is object-sized) a rule joins them through their contact
    assert len(_objects(v, f, MeshObjectConfig(object_size=10.0))) == 1


def test_no_merge_makes_a_wall_like_slab():
    # two 5 cm thin panels in line, 0.6 m long each: their union would be a 1.2 m wall strip
    lo = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    hi = np.array([[0.05, 0.6, 0.9], [0.05, 1.2, 0.9]])
    for cfg, joined in ((MeshObjectConfig(), False), (MeshObjectConfig(slab_length=10.0), True)):
        reg = _Regions(lo, hi, np.array([100, 100]), cfg, SegmentConfig())
        assert reg.union(0, 1) is joined
    # a box next to a panel is no slab: they join (other limits permitting)
    reg = _Regions(np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]), np.array([[0.05, 0.6, 0.9], [0.6, 0.6, 0.5]]),
                   np.array([100, 100]), MeshObjectConfig(), SegmentConfig())
    assert reg.union(0, 1)


def test_attached_rule_joins_a_piece_mostly_enclosed_by_its_neighbour():
    knob = ((0.45, 0.7, 0.3), (0.5, 0.8, 0.4))
    v, f = _mesh([A, knob])
    seg = MeshSegmentConfig(min_triangles=1, k=1e-4)
    base = dict(rest_tolerance=-1.0, footprint_overlap=2.0, small_points=0, clutter_size=0.0)
    assert len(_objects(v, f, MeshObjectConfig(seam_fraction=0.3, **base), seg)) == 1
    assert len(_objects(v, f, MeshObjectConfig(seam_fraction=2.0, convex_fraction=2.0, **base), seg)) > 1


def test_clutter_off_the_floor_and_on_nothing_is_dropped():
    floating = ((2.0, 2.0, 1.0), (2.2, 2.2, 1.2))  # a 20 cm box in the air (a thing on a wall shelf)
    v, f = _mesh([A, floating])
    kept = _objects(v, f)
    assert len(kept) == 1 and _split(v, kept, [[A]])[0] == [0]
    assert len(_objects(v, f, MeshObjectConfig(clutter_size=0.0))) == 2


def test_footprint_overlap_known_answers():
    lo_a, hi_a = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    inside = footprint_overlap(lo_a, hi_a, np.array([[0.2, 0.2, 1.0]]), np.array([[0.6, 0.7, 1.2]]))
    half = footprint_overlap(lo_a, hi_a, np.array([[0.5, 0.0, 0.0]]), np.array([[1.5, 1.0, 1.0]]))
    apart = footprint_overlap(lo_a, hi_a, np.array([[2.0, 0.0, 0.0]]), np.array([[3.0, 1.0, 1.0]]))
    leg = footprint_overlap(lo_a, hi_a, np.array([[0.5, 0.5, 0.0]]), np.array([[0.5, 0.5, 1.0]]))  # zero area
    np.testing.assert_allclose([inside[0], half[0], apart[0], leg[0]], [1.0, 0.5, 0.0, 1.0], atol=1e-9)


def test_config_rejects_out_of_range_values():
    with pytest.raises(ValueError):
        MeshObjectConfig(footprint_overlap=0.0)
    with pytest.raises(ValueError):
        MeshObjectConfig(rounds=-1)


def test_small_rule_joins_small_regions_to_a_neighbour_and_only_them():
    """Every other merge rule off: a 10 x 15 x 15 cm knob on a box's side is cut into segments of a
    few vertices each; with the small rule they all join one region of the box, the box's own
    faces (more than ``small_points`` vertices each) stay apart; without it the knob's faces stay
    objects of their own."""
    knob = ((1.1, 0.65, 0.25), (1.2, 0.8, 0.4))
    v, f = _mesh([A, knob])
    segs = over_segment(v, f, config=FINE)
    limits = SegmentConfig(min_cluster_points=1, min_size=0.01)
    only_small = dict(clutter_size=0.0, convex_fraction=2.0, rest_tolerance=-1.0, footprint_overlap=2.0,
                      seam_fraction=2.0)
    sizes = {}
    for small in (100, 0):
        objs = segment_objects(v, segs, v[:, 2] <= 0.01, MeshObjectConfig(small_points=small, **only_small), limits)
        inst = [set(i.tolist()) for i in objs.instances]
        sizes[small] = sorted(len(o) for o in inst)
        (knob_objects,) = _split(v, inst, [[knob]])
        if small:
            assert len(knob_objects) == 1, sizes  # the whole knob in one object, with a box face
            assert min(sizes[small]) >= small, sizes  # nothing small left on its own
        else:
            assert len(knob_objects) >= 2 and min(sizes[small]) < 100, sizes
    assert len(sizes[100]) < len(sizes[0])
