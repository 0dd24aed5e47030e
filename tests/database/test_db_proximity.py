"""The local proximity search (one probe index, per-part scenes on nearby probes) against the slow
per-part references it replaced, on small inputs."""
from __future__ import annotations

import numpy as np
import pytest
import slow_reference as ref
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part

from scan2cad_jrd.database import proximity
from scan2cad_jrd.database.components import component_boxes, weld
from scan2cad_jrd.database.proximity import (
    ProbeIndex,
    boxes_within,
    make_probes,
    near_pairs,
    near_part_distances,
    nearest_other_part,
    part_bounds,
    part_distance_matrix,
    points_in_boxes,
)
from scan2cad_jrd.database.segment import split_components
from scan2cad_jrd.structures import PartMesh
from scan2cad_jrd.synth import furniture
from scan2cad_jrd.synth.fragmented import fragmented_chair

ATOL = 1e-9  # both sides measure the same float32 scenes; only the float64 arithmetic around them may differ


def _concat_parts(parts):
    offs = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    return PartMesh(np.concatenate([m.vertices for m in parts]),
                    np.concatenate([m.faces + o for m, o in zip(parts, offs)]), "merged")


def _inputs():
    """Small part sets: the box chair, a generated office chair (19 parts) and 40 loose components."""
    return {
        "box_chair": box_chair_parts(),
        "office_chair": list(furniture.random_shape("chair", 6).parts),
        "fragments": split_components(fragmented_chair(40, seed=3).mesh),
    }


@pytest.fixture(scope="module", params=["box_chair", "office_chair", "fragments"])
def case(request):
    parts = _inputs()[request.param]
    probes = make_probes(parts, n_samples=32 * len(parts), min_per_part=16, seed=5)
    lo, hi = part_bounds(parts)
    return parts, probes, float(np.linalg.norm(hi.max(0) - lo.min(0)))


def test_distance_matrix_matches_the_per_part_reference(case):
    parts, probes, _ = case
    want = ref.distance_matrix(parts, probes)
    got = part_distance_matrix(parts, probes)
    np.testing.assert_allclose(got, want, rtol=0, atol=ATOL)


@pytest.mark.parametrize("fraction", [0.0, 0.005, 0.05])
def test_near_distances_hold_exactly_the_pairs_within_the_radius(case, fraction):
    parts, probes, diag = case
    radius = fraction * diag
    want = ref.distance_matrix(parts, probes)
    near = near_part_distances(parts, probes, radius)
    assert np.all(near.pairs[:, 0] < near.pairs[:, 1])
    got = np.full_like(want, np.inf)
    got[near.pairs[:, 0], near.pairs[:, 1]] = near.distance
    iu = np.triu_indices(len(parts), 1)
    inside = want[iu] <= radius
    np.testing.assert_allclose(got[iu][inside], want[iu][inside], rtol=0, atol=ATOL)
    assert np.all(np.isinf(got[iu][~inside]))
    dense = part_distance_matrix(parts, probes, radius)
    np.testing.assert_array_equal(dense[iu], got[iu])


def test_near_pairs_match_the_reference(case):
    parts, probes, diag = case
    radius = 0.01 * diag
    want = ref.near_pairs(parts, probes, radius)
    got = near_pairs(parts, probes, radius)
    np.testing.assert_array_equal(got.probe, want.probe)
    np.testing.assert_array_equal(got.other, want.other)
    np.testing.assert_allclose(got.closest, want.closest, rtol=0, atol=ATOL)
    np.testing.assert_allclose(got.distance, want.distance, rtol=0, atol=ATOL)
    assert len(got.probe) > 0


def test_nearest_other_part_matches_the_reference_row(case):
    parts, probes, _ = case
    want = ref.distance_matrix(parts, probes)
    rng = np.random.default_rng(0)
    for _ in range(5):
        members = rng.random(len(parts)) < 0.3
        if not 0 < members.sum() < len(parts):
            continue
        row = want[members][:, ~members].min(axis=0)
        k, d = nearest_other_part(parts, probes, members)
        assert not members[k]
        assert d == pytest.approx(row.min(), abs=ATOL)
        assert want[members, k].min() == pytest.approx(row.min(), abs=ATOL)


def test_a_far_part_is_found_beyond_the_search_radius():
    a = box_part([0.2, 0.2, 0.2], [0, 0, 0], "a")
    b = box_part([0.2, 0.2, 0.2], [0.9, 0.0, 0.0], "b")
    c = box_part([0.2, 0.2, 0.2], [0.0, 0.0, 0.5], "c")
    probes = make_probes([a, b, c], n_samples=300, seed=1)
    near = near_part_distances([a, b, c], probes, 0.05)
    assert len(near.pairs) == 0
    k, d = nearest_other_part([a, b, c], probes, np.array([False, True, False]))
    assert k == 0 and d == pytest.approx(0.7, abs=1e-6)


def test_probe_index_finds_every_point_in_every_box():
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 1, (4000, 3))
    pts[:500, 2] = 0.5  # a plane of points: slabs along z are crowded
    pts[500:600] = pts[600:700]  # duplicates
    lo = rng.uniform(-0.1, 1.0, (600, 3))
    hi = lo + rng.uniform(0.0, 0.2, (600, 3))
    lo[:5], hi[:5] = -1.0, 2.0  # boxes holding everything
    lo[5:10] = hi[5:10] = pts[:5]  # degenerate boxes exactly on a point
    box, point = ProbeIndex(pts, batch=20000).hits(lo, hi)
    inside = np.all((pts[None] >= lo[:, None]) & (pts[None] <= hi[:, None]), axis=2)
    want = set(zip(*(a.tolist() for a in np.nonzero(inside))))
    got = list(zip(box.tolist(), point.tolist()))
    assert len(got) == len(set(got))
    assert set(got) == want


def test_component_boxes_are_the_pieces_of_each_part():
    frag = fragmented_chair(30, seed=4)
    pieces = split_components(frag.mesh)
    parts = [merged for merged in (_concat_parts(pieces[:10]), _concat_parts(pieces[10:25]), _concat_parts(pieces[25:]))]
    part, lo, hi = component_boxes(parts)
    np.testing.assert_array_equal(np.bincount(part), [10, 15, 5])
    for k, group in enumerate((pieces[:10], pieces[10:25], pieces[25:])):
        glo, ghi = part_bounds(group)
        want = np.concatenate([glo, ghi], 1)
        got = np.concatenate([lo[part == k], hi[part == k]], 1)
        np.testing.assert_array_equal(got[np.lexsort(got.T[::-1])], want[np.lexsort(want.T[::-1])])


def test_boxes_within_against_all_pairs():
    rng = np.random.default_rng(2)
    lo = rng.uniform(0, 1, (300, 3))
    hi = lo + rng.uniform(0, 0.1, (300, 3))
    hi[:3, 0] = 5.0  # long boxes
    for gap in (0.0, 0.02, 0.3):
        sep = np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])
        i, j = np.nonzero(np.triu(np.all(sep <= gap, axis=2), k=1))
        np.testing.assert_array_equal(boxes_within(lo, hi, gap), np.stack([i, j], 1))


def test_points_in_boxes_is_the_same_dense_or_indexed(monkeypatch):
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (3000, 3))
    lo = rng.uniform(-0.1, 1.0, (200, 3))
    hi = lo + rng.uniform(0.0, 0.3, (200, 3))
    dense = set(zip(*(a.tolist() for a in points_in_boxes(pts, lo, hi))))
    monkeypatch.setattr(proximity, "DENSE_BOX_TESTS", 0)
    indexed = set(zip(*(a.tolist() for a in points_in_boxes(pts, lo, hi))))
    assert dense == indexed and len(dense) > 1000


def test_weld_matches_a_row_wise_unique():
    rng = np.random.default_rng(4)
    v = rng.integers(-50, 50, (5000, 3)) * 0.01 + rng.uniform(-1e-9, 1e-9, (5000, 3))
    got = weld(v, 1e-4)
    _, want = np.unique(np.round(v / 1e-4).astype(np.int64), axis=0, return_inverse=True)
    np.testing.assert_array_equal(got, want.reshape(-1))
    far = np.concatenate([v, [[1e3, 0, 0]]])  # more than 2^21 cells: the row-wise path
    _, want = np.unique(np.round(far / 1e-4).astype(np.int64), axis=0, return_inverse=True)
    np.testing.assert_array_equal(weld(far, 1e-4), want.reshape(-1))
