"""Automatic segmentation (connected components, small ones merged) and part merging."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
import slow_reference
from scipy.optimize import linear_sum_assignment

from scan2cad_jrd.database.geometry import part_areas
from scan2cad_jrd.database import segment
from scan2cad_jrd.database.proximity import PartDistances, make_probes, part_bounds, part_distance_matrix
from scan2cad_jrd.database.segment import (
    SegmentConfig,
    component_labels,
    merge_plan,
    segment_mesh,
    split_by_label,
    split_components,
    submesh,
)
from scan2cad_jrd.structures import PartMesh
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part
from scan2cad_jrd.synth.fragmented import KINDS, fragmented_chair


def merged(parts, name="model") -> PartMesh:
    offs = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    return PartMesh(np.concatenate([m.vertices for m in parts]),
                    np.concatenate([m.faces + o for m, o in zip(parts, offs)]), name)


def box_iou(a: PartMesh, b: PartMesh) -> float:
    lo = np.maximum(a.vertices.min(0), b.vertices.min(0))
    hi = np.minimum(a.vertices.max(0), b.vertices.max(0))
    inter = np.prod(np.clip(hi - lo, 0, None))
    va, vb = np.prod(np.ptp(a.vertices, 0)), np.prod(np.ptp(b.vertices, 0))
    return float(inter / (va + vb - inter))


def assert_recovers(original, found, min_iou=0.99):
    """Same count, and a one-to-one matching (max total box IoU; crossed legs share a box) in which
    every part's box IoU is at least ``min_iou``."""
    assert len(found) == len(original)
    iou = np.array([[box_iou(o, f) for f in found] for o in original])
    rows, cols = linear_sum_assignment(-iou)
    assert iou[rows, cols].min() >= min_iou, iou[rows, cols]


def test_components_of_a_merged_box_chair_recover_its_parts():
    parts = box_chair_parts()
    found = split_components(merged(parts))
    assert_recovers(parts, found, 1.0 - 1e-9)
    areas = part_areas(found)
    assert np.all(np.diff(areas) <= 1e-12)  # largest first


def test_components_of_a_generated_model_recover_its_parts():
    furniture = pytest.importorskip("scan2cad_jrd.synth.furniture")
    checked = 0
    for cat in ("chair", "table", "cabinet"):
        src = furniture.random_shape(cat, seed=11)
        # parts that are themselves one connected piece (a generated part may be several pieces)
        singles = [m for m in src.parts if len(split_components(m)) == 1]
        if len(singles) < 2:
            continue
        found = segment_mesh(merged(singles), SegmentConfig(min_area_fraction=0.0, min_volume_fraction=0.0))
        assert_recovers(singles, found, 0.99)
        checked += 1
    assert checked >= 2


def test_seams_are_welded_before_components():
    box = trimesh.creation.box()
    box.unmerge_vertices()  # every face its own vertices, as after UV seams
    assert len(box.vertices) == 36
    labels = component_labels(np.asarray(box.vertices), np.asarray(box.faces), weld_distance=1e-9)
    assert labels.max() == 0


def test_small_components_join_their_nearest_neighbour():
    parts = box_chair_parts()
    screw = box_part([0.01, 0.01, 0.01], [0.4, -0.35, 0.1], "screw")  # against leg0's side... inside it
    bolt = box_part([0.01, 0.01, 0.01], [-0.4, 0.35 - 0.035, 0.2], "bolt")  # on leg2's face
    found = segment_mesh(merged(parts + [screw, bolt]))
    assert len(found) == 6
    assert_recovers(parts, found, 0.85)  # the bolt widens its leg's box a little (6 -> 7 cm)
    # the bolt's vertices went to leg2 (the part at x=-0.4, y=0.35)
    owner = [k for k, f in enumerate(found) if np.any(np.all(np.isclose(f.vertices, bolt.vertices[0]), axis=1))]
    assert len(owner) == 1 and np.allclose(found[owner[0]].vertices[:, :2].mean(0), [-0.4, 0.35], atol=0.02)


def test_merge_plan_caps_the_part_count_smallest_first():
    parts = box_chair_parts()
    areas = part_areas(parts)
    lo = np.stack([m.vertices.min(0) for m in parts])
    hi = np.stack([m.vertices.max(0) for m in parts])
    d = part_distance_matrix(parts, make_probes(parts, n_samples=600, seed=0))
    groups = merge_plan(areas, lo, hi, d, max_parts=3)
    assert groups.max() + 1 == 3
    # the legs are smallest; they join the seat, their only neighbour; seat and back stay apart
    assert groups[0] != groups[5]
    assert len({groups[i] for i in range(1, 5)} | {groups[0]}) <= 2
    np.testing.assert_array_equal(merge_plan(areas, lo, hi, d), np.arange(6))


def test_part_distance_matrix_against_brute_force():
    a = box_part([0.2, 0.2, 0.2], [0, 0, 0], "a")
    b = box_part([0.2, 0.2, 0.2], [0.5, 0.0, 0.0], "b")
    c = box_part([0.2, 0.2, 0.2], [0.0, 0.0, 0.7], "c")
    d = part_distance_matrix([a, b, c], make_probes([a, b, c], n_samples=300, seed=1))
    want = np.array([[0, 0.3, 0.5], [0.3, 0, np.hypot(0.3, 0.5)], [0.5, np.hypot(0.3, 0.5), 0]])
    np.testing.assert_allclose(d, want, atol=1e-6)


def _random_merge_case(rng, p):
    areas = rng.uniform(0.01, 1.0, p)
    lo = rng.uniform(0, 1, (p, 3))
    hi = lo + rng.uniform(0.01, 0.3, (p, 3))
    d = rng.uniform(0.0, 1.0, (p, p))
    d = np.minimum(d, d.T)
    np.fill_diagonal(d, 0.0)
    return areas, lo, hi, d


@pytest.mark.parametrize("seed", range(6))
def test_merge_plan_matches_the_dense_reference(seed):
    rng = np.random.default_rng(seed)
    areas, lo, hi, d = _random_merge_case(rng, 40)
    vol = np.prod(hi - lo, axis=1)
    kw = dict(min_area=np.quantile(areas, 0.6), min_volume=np.quantile(vol, 0.8), max_parts=7)
    want = slow_reference.merge_plan(areas, lo, hi, d, **kw)
    np.testing.assert_array_equal(merge_plan(areas, lo, hi, d, **kw), want)
    # the same from the pairs within a radius, with the exact nearest group asked for the rest
    radius = np.quantile(d[np.triu_indices(40, 1)], 0.02)
    i, j = np.nonzero(np.triu(d <= radius, k=1))
    near = PartDistances(np.stack([i, j], 1), d[i, j], float(radius))
    asked = []

    def nearest(members):
        asked.append(members.sum())
        row = d[members][:, ~members].min(axis=0)
        k = int(np.argmin(row))
        return int(np.flatnonzero(~members)[k]), float(row[k])

    np.testing.assert_array_equal(merge_plan(areas, lo, hi, near, nearest=nearest, **kw), want)
    assert asked  # the radius was small enough that some group needed the fallback
    with pytest.raises(ValueError, match="no known distance"):
        merge_plan(areas, lo, hi, near, **kw)


def test_split_by_label_matches_one_submesh_per_label():
    parts = box_chair_parts()
    mesh = merged(parts)
    labels = np.random.default_rng(0).integers(0, 4, len(mesh.faces))
    got = split_by_label(mesh, labels, [f"p{k}" for k in range(4)])
    for k, g in enumerate(got):
        want = submesh(mesh, labels == k, f"p{k}")
        np.testing.assert_array_equal(g.vertices, want.vertices)
        np.testing.assert_array_equal(g.faces, want.faces)
        assert g.name == want.name


@pytest.mark.parametrize("n", [16, 200])
def test_components_of_a_fragmented_chair_are_its_boxes(n):
    frag = fragmented_chair(n, seed=1)
    assert len(frag.mesh.vertices) == 32 * n and len(frag.mesh.faces) == 20 * n
    comps = split_components(frag.mesh)
    assert len(comps) == n
    lo, hi = part_bounds(comps)
    got = np.concatenate([lo, hi], 1)
    want = np.concatenate([frag.lo, frag.hi], 1)
    # every component is one generated box (same corners), one to one
    got, want = got[np.lexsort(got.T[::-1])], want[np.lexsort(want.T[::-1])]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(np.bincount(frag.kind, minlength=len(KINDS)) > 0)


def test_segmenting_fragments_matches_the_slow_reference(monkeypatch):
    mesh = fragmented_chair(60, seed=2).mesh
    fast = segment_mesh(mesh, seed=4)
    # the reference: every pairwise distance measured per part and the dense merge
    monkeypatch.setattr(segment, "near_part_distances",
                        lambda parts, probes, radius: slow_reference.distance_matrix(parts, probes))
    monkeypatch.setattr(segment, "merge_plan",
                        lambda *a, nearest=None, **k: slow_reference.merge_plan(*a, **k))
    slow = segment_mesh(mesh, seed=4)
    assert 1 < len(fast) < 60
    assert [m.name for m in fast] == [m.name for m in slow]
    for f, s in zip(fast, slow):
        np.testing.assert_array_equal(f.vertices, s.vertices)
        np.testing.assert_array_equal(f.faces, s.faces)
