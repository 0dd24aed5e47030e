"""The paper's baselines: classical MDS, the chamfer matrix, R, Classif., DF restriction, the Poisson row."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from scan2cad_jrd.geometry.chamfer import chamfer_reference
from scan2cad_jrd.geometry.deform import take_sources
from scan2cad_jrd.geometry.poisson import PoissonConfig
from scan2cad_jrd.models.deformation import DeformationConfig, DeformationNetwork, n_parts_of
from scan2cad_jrd.models.inference import SourceIndex
from scan2cad_jrd.structures.source_batch import SourceGeometry
from scan2cad_jrd.synth.furniture import random_shape
from scan2cad_jrd.training.baselines import (ClassifierConfig, EmbeddingConfig, best_fit_labels, chamfer_retrieval,
                                             classical_mds, dar_config, fit_chamfer_embedding,
                                             restrict_deformation_state, source_chamfer_matrix, train_classifier,
                                             uniform_config)
from scan2cad_jrd.training.evaluate import evaluate_poisson, evaluate_scan_points
from scan2cad_jrd.training.joint import JointConfig
from scan2cad_jrd.training.targets import TargetConfig, TargetSet, make_targets

N_SAMPLES = 256


def box_surface(rng: np.random.Generator, center, half, n: int) -> np.ndarray:
    """(n, 3) points on the surface of an axis-aligned box."""
    u = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    u[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    return np.asarray(center) + np.asarray(half) * u


def box_geometry(parts, seed: int) -> SourceGeometry:
    """A source made of boxes ``parts`` = [(centre, half), ...] with no contacts (identity projection)."""
    rng = np.random.default_rng(seed)
    counts = np.full(len(parts), N_SAMPLES // len(parts))
    counts[: N_SAMPLES - counts.sum()] += 1
    samples = np.concatenate([box_surface(rng, c, h, k) for (c, h), k in zip(parts, counts)])
    part = np.repeat(np.arange(len(parts)), counts)
    default = np.array([list(c) + list(h) for c, h in parts], np.float32)
    return SourceGeometry(samples, part, default, np.eye(6 * len(parts), dtype=np.float32))


def shapes():
    """Six clearly different sources (1–3 parts)."""
    return [
        [((0, 0, 0), (0.3, 0.3, 0.3))],
        [((0, 0, 0), (0.5, 0.1, 0.1))],
        [((0, 0, 0), (0.1, 0.1, 0.5))],
        [((0, 0, -0.2), (0.4, 0.4, 0.05)), ((0, 0, 0.2), (0.05, 0.05, 0.2))],
        [((-0.3, 0, 0), (0.1, 0.3, 0.3)), ((0.3, 0, 0), (0.1, 0.3, 0.3))],
        [((0, 0, 0.3), (0.4, 0.2, 0.03)), ((-0.3, 0, 0), (0.03, 0.03, 0.3)), ((0.3, 0, 0), (0.03, 0.03, 0.3))],
    ]


@pytest.fixture(scope="module")
def index() -> SourceIndex:
    return SourceIndex.from_geometries([box_geometry(p, i) for i, p in enumerate(shapes())], 128)


def targets_from_sources(index: SourceIndex, seed: int, noise: float = 0.005) -> TargetSet:
    rng = np.random.default_rng(seed)
    pts = index.batch.samples.numpy() + rng.normal(0, noise, index.batch.samples.shape).astype(np.float32)
    n = len(pts)
    return TargetSet(pts.astype(np.float32), pts.astype(np.float32), np.zeros(n, bool),
                     np.array(["chair"] * n), np.array([f"t{i}" for i in range(n)]))


def test_mds_of_points_on_a_line_recovers_their_order():
    x = np.array([0.0, 0.7, 1.1, 2.5, 3.0, 4.2])
    perm = np.random.default_rng(0).permutation(len(x))
    d = np.abs(x[perm][:, None] - x[perm][None, :])
    res = classical_mds(d, dim=3)
    assert res.coords.shape[1] == 1  # a line has one positive eigenvalue
    coord = res.coords[:, 0]
    order = np.argsort(coord)
    assert np.array_equal(perm[order], np.arange(len(x))) or np.array_equal(perm[order[::-1]], np.arange(len(x)))
    np.testing.assert_allclose(np.abs(coord[:, None] - coord[None, :]), d, atol=1e-9)
    assert res.explained == pytest.approx(1.0)


def test_mds_recovers_planar_distances():
    p = np.random.default_rng(1).normal(size=(12, 2))
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    res = classical_mds(d, dim=5)
    assert res.coords.shape == (12, 2)
    np.testing.assert_allclose(np.linalg.norm(res.coords[:, None] - res.coords[None], axis=-1), d, atol=1e-9)


def test_mds_rejects_bad_matrices():
    with pytest.raises(ValueError, match=r"\(3, 2\)"):
        classical_mds(np.zeros((3, 2)), 2)
    with pytest.raises(ValueError, match="no positive"):
        classical_mds(np.zeros((4, 4)), 2)


def test_source_chamfer_matrix_matches_reference(index):
    m = source_chamfer_matrix(index, n_points=0, chunk=4)
    n = len(index)
    assert m.shape == (n, n) and np.allclose(m, m.T) and np.all(np.diag(m) == 0)
    s = index.batch.samples
    ref = chamfer_reference(s[[1, 3]], s[[4, 5]]).numpy()
    np.testing.assert_allclose([m[1, 4], m[3, 5]], ref, rtol=1e-5)


def test_chamfer_retrieval_finds_the_source_itself(index):
    top = chamfer_retrieval(index, targets_from_sources(index, 3), k=3, n_points=0)
    assert top.shape == (len(index), 3)
    assert np.array_equal(top[:, 0], np.arange(len(index)))


def test_chamfer_embedding_retrieves_sources(index):
    fit = fit_chamfer_embedding(index, EmbeddingConfig(dim=8, matrix_points=0, n_points=128, steps=150,
                                                       encoder_widths=(32, 64), encoder_head=(64,), batch_size=12))
    assert fit.losses[-10:].mean() < 0.25 * fit.losses[:10].mean()
    top = fit.model.retrieve(targets_from_sources(index, 4).points, k=2)
    assert top.shape == (len(index), 2) and top.min() >= 0 and top.max() < len(index)
    assert (top[:, 0] == np.arange(len(index))).mean() >= 0.5


def test_classifier_trains_and_predicts_valid_sources(index):
    train = targets_from_sources(index, 5)
    labels = np.arange(len(index))
    cfg = ClassifierConfig(feature_dim=32, encoder_widths=(32, 64), encoder_head=(64,), n_points=128, steps=150,
                           batch_size=12, lr=3e-3)
    fit = train_classifier(index, train, labels, cfg)
    assert fit.losses[-10:].mean() < fit.losses[:10].mean()
    top = fit.model.retrieve(targets_from_sources(index, 6).points, k=5)
    assert top.shape == (len(index), 5) and top.min() >= 0 and top.max() < len(index)
    assert all(len(set(r)) == 5 for r in top.tolist())
    assert (top[:, 0] == labels).mean() >= 0.5
    with pytest.raises(ValueError, match="labels"):
        train_classifier(index, train, labels[:3], cfg)


def test_best_fit_labels_pick_the_source_itself(index):
    torch.manual_seed(0)
    net = DeformationNetwork(DeformationConfig(n_parts=n_parts_of([box_geometry(p, 0) for p in shapes()]),
                                               encoder_widths=(16, 32), encoder_head=(32,), alpha=1e-4))
    labels = best_fit_labels(net, index, targets_from_sources(index, 7, noise=0.002), n_points=0)
    assert np.array_equal(labels, np.arange(len(index)))  # a near-zero deformation: each target fits its source


def test_restricted_deformation_state_deforms_like_the_full_network(index):
    geoms = [box_geometry(p, i) for i, p in enumerate(shapes())]
    torch.manual_seed(1)
    full = DeformationNetwork(DeformationConfig(n_parts=n_parts_of(geoms), encoder_widths=(16, 32), encoder_head=(32,)))
    keep = np.array([1, 3, 5])
    sub_geoms = [geoms[i] for i in keep]
    small = DeformationNetwork(DeformationConfig(n_parts=n_parts_of(sub_geoms), encoder_widths=(16, 32), encoder_head=(32,)))
    small.load_state_dict(restrict_deformation_state(full.state_dict(), n_parts_of(geoms), keep))
    sub_index = SourceIndex.from_geometries(sub_geoms, 64)
    tgt = torch.from_numpy(targets_from_sources(index, 8).points[:3])
    with torch.no_grad():
        a = full(tgt, torch.from_numpy(keep), take_sources(index.batch, keep))
        b = small(tgt, torch.arange(3), sub_index.batch)
    torch.testing.assert_close(a.deformed, b.deformed, atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="source codes"):
        restrict_deformation_state(full.state_dict(), n_parts_of(geoms)[:4], [0])


def test_joint_switches():
    j = JointConfig(steps=10, ido_steps=3)
    d = dar_config(j)
    assert (d.train_deformation, d.train_retrieval, d.sampling, d.ido_steps) == (False, True, "uniform", 0)
    u = uniform_config(j)
    assert (u.sampling, u.train_deformation) == ("uniform", True)


def test_poisson_row_is_finite_on_a_tiny_partial_scan():
    ts = make_targets([random_shape("table", 7), random_shape("chair", 8)],
                      TargetConfig(n_points=512, partial_fraction=1.0, scan_width=96, scan_height=72), seed=0)
    assert ts.is_partial.all()
    res = evaluate_poisson(ts, PoissonConfig(depth=6, n_samples=512))
    assert res.chamfer.shape == (2,) and np.all(np.isfinite(res.chamfer)) and np.all(res.chamfer > 0)
    assert np.all(res.chamfer < 0.1)  # a canonical object has unit diagonal: the surface lies near the shape
    scan = evaluate_scan_points(ts)
    assert np.all(scan.fidelity == 0) and np.all(np.isfinite(scan.chamfer))
