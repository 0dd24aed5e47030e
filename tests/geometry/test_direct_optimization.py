"""Direct optimisation recovers known deformations, per-pair early stopping, partial targets."""
from __future__ import annotations

import pytest
import torch

from scan2cad_jrd.geometry.chamfer import chamfer_distance, one_sided_chamfer
from scan2cad_jrd.geometry.deform import deform_samples, params_from_raw
from scan2cad_jrd.geometry.direct_optimization import DOConfig, direct_optimize
from scan2cad_jrd.geometry.symmetry import symmetry_loss
from scan2cad_jrd.structures import collate_sources


def _known_targets(batch, seed):
    """Targets deformed from the sources by random contact-preserving changes (parts keep >= 0.2 of
    their size), their points shuffled. Returns (true params (B, P, 6), targets (B, S, 3))."""
    g = torch.Generator().manual_seed(seed)
    d = batch.default_params
    dc = 0.03 * torch.randn(d[..., :3].shape, generator=g)
    dh = d[..., 3:] * (0.25 * torch.randn(d[..., 3:].shape, generator=g)).clamp(-0.4, 0.4)
    true = params_from_raw(batch, torch.cat([dc, dh], -1), 1.0)
    target = deform_samples(batch, true)
    perm = torch.randperm(target.shape[1], generator=g)
    return true, target[:, perm].contiguous()


def _sources(chair_source, seed, n=6):
    return collate_sources([chair_source(10 * seed + i) for i in range(n)])


@pytest.mark.parametrize("seed", [0, 5, 7])
def test_do_recovers_known_parameters(chair_source, seed):
    batch = _sources(chair_source, seed)
    true, target = _known_targets(batch, seed)
    start = chamfer_distance(deform_samples(batch, batch.default_params), target)
    res = direct_optimize(batch, target, DOConfig(steps=400, lr=5e-3, tolerance=1e-5, patience=30))
    end = chamfer_distance(deform_samples(batch, res.params), target)
    assert res.params.shape == batch.default_params.shape and res.steps_run.shape == (6,)
    assert torch.all(end < 0.01 * start), (start, end)
    torch.testing.assert_close(res.loss, end, rtol=1e-4, atol=1e-8)
    # The boxes themselves come back.
    assert float((res.params - true).abs().max()) < 1e-3


def test_converged_pairs_stop_early_and_keep_their_best(chair_source):
    batch = _sources(chair_source, 2, n=3)
    _, target = _known_targets(batch, 2)
    # Pair 0's target is its own undeformed shape: it starts at the optimum.
    target[0] = batch.samples[0]
    res = direct_optimize(batch, target, DOConfig(steps=200, patience=5, tolerance=1e-3))
    assert int(res.steps_run[0]) <= 10
    assert int(res.steps_run[1]) > int(res.steps_run[0])
    torch.testing.assert_close(res.params[0], batch.default_params[0], rtol=0, atol=0)
    assert float(res.loss[0]) < 1e-12


def test_do_from_init_raw_and_input_checks(chair_source):
    batch = _sources(chair_source, 3, n=2)
    true, target = _known_targets(batch, 3)
    # Starting from the true change (it is in the projection's range) the loss is ~0 from step 1.
    true_raw = true - batch.default_params
    res = direct_optimize(batch, target, DOConfig(steps=20), init_raw=true_raw)
    assert torch.all(res.loss < 1e-9)
    assert torch.all(res.steps_run <= 20)
    with pytest.raises(ValueError, match="init_raw"):
        direct_optimize(batch, target, DOConfig(steps=2), init_raw=torch.zeros(2, 4, 6))
    with pytest.raises(ValueError, match="targets"):
        direct_optimize(batch, target[:1], DOConfig(steps=2))


def test_symmetry_weight_keeps_the_fit_symmetric(chair_source):
    batch = _sources(chair_source, 8, n=3)
    _, target = _known_targets(batch, 8)  # random changes: the targets are not x-symmetric
    plain = direct_optimize(batch, target, DOConfig(steps=150))
    sym = direct_optimize(batch, target, DOConfig(steps=150, symmetry_weight=5.0))
    def sym_of(params):
        return symmetry_loss(deform_samples(batch, params), batch.symmetry_plane, batch.has_symmetry)
    assert torch.all(sym_of(sym.params) < 0.6 * sym_of(plain.params))


def test_one_sided_fits_a_partial_target(chair_source):
    batch = _sources(chair_source, 6, n=3)
    _, target = _known_targets(batch, 6)
    # Keep only the front half of every target (y < 0): a partial scan.
    partial, lengths = [], []
    for t in target:
        keep = t[t[:, 1] < 0.0]
        lengths.append(len(keep))
        partial.append(keep)
    n = max(lengths)
    padded = torch.zeros(3, n, 3)
    for i, k in enumerate(partial):
        padded[i, : len(k)] = k
    lengths = torch.tensor(lengths)
    start = one_sided_chamfer(padded, deform_samples(batch, batch.default_params), x_lengths=lengths)
    res = direct_optimize(batch, padded, DOConfig(steps=300, one_sided=True), target_lengths=lengths)
    end = one_sided_chamfer(padded, deform_samples(batch, res.params), x_lengths=lengths)
    assert torch.all(end < 0.01 * start), (start, end)


def test_do_config_validation():
    with pytest.raises(ValueError):
        DOConfig(steps=0)
    with pytest.raises(ValueError):
        DOConfig(lr=-1.0)
    with pytest.raises(ValueError):
        DOConfig(min_scale=1.5)
