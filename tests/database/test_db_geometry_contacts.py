"""Boxes, samples, box-local coordinates, the contact graph, its projection and symmetry."""
from __future__ import annotations

import numpy as np
import pytest

from scan2cad_jrd.database.contacts import (
    contact_constraints,
    find_contacts,
    joint_positions,
    nullspace_projection,
)
from scan2cad_jrd.database.geometry import (
    allocate_samples,
    box_local,
    deform_local,
    deformed_parts,
    part_boxes,
    sample_parts,
)
from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.prepare import prepare_source
from scan2cad_jrd.database.proximity import make_probes
from scan2cad_jrd.database.symmetry import check_x_symmetry
from scan2cad_jrd.structures import collate_sources
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part


@pytest.fixture(scope="module")
def chair_record():
    return prepare_source(box_chair_parts(), source_id="box_chair", category="chair")


def test_default_parameters_reproduce_samples(chair_record):
    g = chair_record.geometry
    assert g.samples.shape == (2048, 3) and g.samples.dtype == np.float32
    u = g.samples_local()
    p = g.default_params[g.sample_part]
    np.testing.assert_allclose(p[:, :3] + p[:, 3:] * u, g.samples, rtol=0, atol=1e-6)
    # the same through a padded batch (torch), next to a source with fewer parts
    other = prepare_source(box_chair_parts()[:3], source_id="three", category="chair").geometry
    b = collate_sources([other, g])
    params = b.default_params[1][b.sample_part[1]]
    x = params[:, :3] + params[:, 3:] * b.samples_local[1]
    np.testing.assert_allclose(x.numpy(), g.samples, rtol=0, atol=1e-6)
    # and the part meshes: vertices through their box-local coordinates
    s = chair_record.source
    for m, d in zip(s.parts, deformed_parts(s, s.default_parameters())):
        np.testing.assert_allclose(d.vertices, m.vertices, rtol=0, atol=1e-12)


def test_samples_spread_by_area_with_minimum():
    counts = allocate_samples(np.array([10.0, 1.0, 0.0, 5.0]), 100, 4)
    assert counts.sum() == 100 and counts.min() >= 4
    assert counts[0] > counts[3] > counts[1] >= counts[2] == 4
    np.testing.assert_array_equal(counts, allocate_samples(np.array([10.0, 1.0, 0.0, 5.0]), 100, 4))
    with pytest.raises(ValueError):
        allocate_samples(np.ones(30), 100, 4)


def test_samples_lie_on_their_part_and_face(chair_parts):
    s = sample_parts(chair_parts, 512, min_per_part=8, seed=3)
    assert np.bincount(s.part).min() >= 8 and len(s.points) == 512
    for k, m in enumerate(chair_parts):
        sel = s.part == k
        tri = m.vertices[m.faces[s.face[sel]]]
        # a point on triangle (a, b, c): the triangle areas it splits off add up to the full area
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        x = s.points[sel]
        full = np.linalg.norm(np.cross(b - a, c - a), axis=1)
        split = sum(np.linalg.norm(np.cross(q - x, r - x), axis=1) for q, r in ((a, b), (b, c), (c, a)))
        np.testing.assert_allclose(split, full, rtol=1e-9, atol=1e-12)
    again = sample_parts(chair_parts, 512, min_per_part=8, seed=3)
    np.testing.assert_array_equal(again.points, s.points)


def test_box_local_round_trip_with_batch_dims():
    rng = np.random.default_rng(0)
    c, h = rng.normal(size=(3, 3)), rng.uniform(0.1, 1.0, size=(3, 3))
    part = rng.integers(0, 3, size=50)
    x = rng.normal(size=(50, 3))
    u = box_local(x, part, c, h)
    np.testing.assert_allclose(deform_local(u, part, np.concatenate([c, h], 1)), x, atol=1e-12)
    params = np.stack([np.concatenate([c, h], 1), np.concatenate([c + 1, 2 * h], 1)])
    y = deform_local(u, part, params)
    assert y.shape == (2, 50, 3)
    np.testing.assert_allclose(y[1], c[part] + 1 + 2 * (x - c[part]), atol=1e-12)


def test_min_thickness_for_flat_parts():
    flat = box_part([1.0, 1.0, 0.0], [0, 0, 0], "panel")
    boxes = part_boxes([flat], min_half_extent=0.005)
    np.testing.assert_allclose(boxes.half_extents, [[0.5, 0.5, 0.005]])
    assert boxes.thickened.tolist() == [True]


def test_contact_graph_of_the_box_chair(chair_record):
    s = chair_record.source
    assert sorted(map(tuple, s.contacts.tolist())) == [(0, 1), (0, 2), (0, 3), (0, 4), (0, 5)]
    seat_bottom = s.parts[0].vertices[:, 2].min()
    for k in range(4):  # leg joints: on the seat's underside, inside the leg's footprint
        q = s.contact_points[k]
        leg = s.parts[k + 1].vertices
        assert abs(q[2] - seat_bottom) < 0.01
        assert np.all(q[:2] >= leg[:, :2].min(0) - 1e-9) and np.all(q[:2] <= leg[:, :2].max(0) + 1e-9)


def test_gap_against_tolerance():
    a = box_part([0.2, 0.2, 0.2], [0, 0, 0], "a")
    near = box_part([0.2, 0.2, 0.2], [0.205, 0, 0], "b")  # 0.005 gap along x
    far = box_part([0.2, 0.2, 0.2], [0.5, 0, 0], "c")  # 0.195 from b
    parts = [a, near, far]
    c = find_contacts(parts, make_probes(parts, n_samples=600, seed=0), tolerance=0.01)
    assert c.pairs.tolist() == [[0, 1]]
    np.testing.assert_allclose(c.gaps[0], 0.005, atol=1e-5)  # exact point-to-surface distance
    np.testing.assert_allclose(c.points[0][0], 0.1025, atol=1e-4)  # joint: the middle of the gap


def _slow_constraints(pairs, points, centers, half):
    p = len(centers)
    rows = []
    for (a, b), q in zip(pairs, points):
        for d in range(3):
            r = np.zeros(6 * p)
            r[6 * a + d] = 1.0
            r[6 * a + 3 + d] = (q[d] - centers[a, d]) / half[a, d]
            r[6 * b + d] = -1.0
            r[6 * b + 3 + d] = -(q[d] - centers[b, d]) / half[b, d]
            rows.append(r)
    return np.array(rows)


def test_constraints_and_projection_against_slow_references(chair_record):
    s = chair_record.source
    a_mat = contact_constraints(s.contacts, s.contact_points, s.box_centers, s.box_half_extents)
    np.testing.assert_array_equal(a_mat, _slow_constraints(s.contacts, s.contact_points, s.box_centers, s.box_half_extents))
    theta0 = s.default_parameters().reshape(-1)
    np.testing.assert_allclose(a_mat @ theta0, 0.0, atol=1e-12)
    # reference: numpy's SVD, the rows of V^T past the numerical rank span the null space
    _, sv, vt = np.linalg.svd(a_mat, full_matrices=True)
    n = vt[int(np.sum(sv > 1e-7 * sv[0])):].T
    proj = nullspace_projection(a_mat, a_mat.shape[1])
    np.testing.assert_allclose(proj, n @ n.T, atol=1e-10)
    np.testing.assert_allclose(chair_record.geometry.projection, proj, atol=1e-6)


def test_projection_is_idempotent_symmetric_and_keeps_joints(chair_record):
    s, g = chair_record.source, chair_record.geometry
    for proj in (g.projection, g.projection.astype(np.float64)):
        np.testing.assert_allclose(proj @ proj, proj, atol=1e-6)
        np.testing.assert_allclose(proj, proj.T, atol=1e-6)
    size = np.linalg.norm(np.ptp(np.concatenate([m.vertices for m in s.parts]), axis=0))
    theta0 = s.default_parameters().reshape(-1)
    rng = np.random.default_rng(7)
    for _ in range(5):
        delta = rng.normal(scale=0.1, size=theta0.shape)
        theta = (theta0 + g.projection.astype(np.float64) @ delta).reshape(-1, 6)
        wa, wb = joint_positions(theta, s.contacts, s.contact_points, s.box_centers, s.box_half_extents)
        assert np.abs(wa - wb).max() < 1e-6 * size
        # without the projection the same change pulls the joints apart
        wa, wb = joint_positions((theta0 + delta).reshape(-1, 6), s.contacts, s.contact_points,
                                 s.box_centers, s.box_half_extents)
        assert np.abs(wa - wb).max() > 1e-3 * size
    np.testing.assert_allclose(g.projection @ theta0, theta0, atol=1e-5)


def test_dependent_rows_do_not_over_constrain(chair_record):
    s = chair_record.source
    a_mat = contact_constraints(s.contacts, s.contact_points, s.box_centers, s.box_half_extents)
    doubled = np.concatenate([a_mat, a_mat, 2.0 * a_mat])  # every contact listed three times
    np.testing.assert_allclose(nullspace_projection(doubled, a_mat.shape[1]), nullspace_projection(a_mat, a_mat.shape[1]), atol=1e-9)
    rank = np.linalg.matrix_rank(a_mat)
    assert round(np.trace(nullspace_projection(doubled, a_mat.shape[1]))) == a_mat.shape[1] - rank
    np.testing.assert_array_equal(nullspace_projection(np.zeros((0, 12)), 12), np.eye(12))


def test_symmetry_detected_and_rejected():
    sym = IngestConfig()
    rec = prepare_source(box_chair_parts(), source_id="sym", config=sym)
    np.testing.assert_array_equal(rec.source.symmetry_plane, [1.0, 0.0, 0.0, 0.0])
    assert rec.source.meta["symmetry_rms"] < 1e-6
    parts = box_chair_parts()
    parts[5] = box_part([0.3, 0.06, 0.6], [0.3, 0.37, 0.88], "back")  # a back only on the right
    rec = prepare_source(parts, source_id="asym", config=sym)
    assert rec.source.symmetry_plane is None and rec.geometry.symmetry_plane is None
    assert rec.source.meta["symmetry_rms"] > 0.01
    # the check itself, on mirrored vs unmirrored geometry
    v = np.concatenate([m.vertices for m in parts])
    offs = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    f = np.concatenate([m.faces + o for m, o in zip(parts, offs)])
    s = sample_parts(parts, 1024, min_per_part=8, seed=0).points
    res = check_x_symmetry(v, f, s, tolerance=0.01, x0=0.0)
    assert res.plane is None and res.chamfer == pytest.approx(2 * res.rms**2)


def test_projection_rank_tolerance_known_answer():
    """A singular value at or below ``rank_rtol * s_max`` counts as zero: diag(1, 1e-9) has a 1-D
    null space at the default tolerance and none at a tighter one."""
    a = np.diag([1.0, 1e-9])
    np.testing.assert_allclose(nullspace_projection(a, 2), np.diag([0.0, 1.0]), atol=1e-15)
    np.testing.assert_allclose(nullspace_projection(a, 2, rank_rtol=1e-12), np.zeros((2, 2)), atol=1e-15)
    np.testing.assert_allclose(nullspace_projection(np.zeros((3, 2)), 2), np.eye(2), atol=1e-15)
