"""The neural deformation module: mixed part counts, padding, gradients, candidates, config."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from scan2cad_jrd.config.loader import config_from_mapping
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.geometry.deform import deform_samples, params_from_raw
from scan2cad_jrd.models.deformation import DeformationConfig, DeformationNetwork, n_parts_of
from scan2cad_jrd.structures import collate_sources
from scan2cad_jrd.training.sampling import box_source_geometry

SMALL = dict(encoder_widths=(16, 32, 64), encoder_head=(64,), target_dim=32, source_dim=24, part_dim=8, hidden=(48, 32))


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Run with one torch thread, restored afterwards: on the shared 2-core machine two OpenMP threads
    wait on each other whenever one is descheduled, which made these tests ~15x slower under load."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _database(parts=(3, 16, 5, 3), n_samples=128, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for p in parts:
        c = rng.uniform(-0.3, 0.3, (p, 3))
        h = rng.uniform(0.05, 0.2, (p, 3))
        out.append(box_source_geometry(c, h, n_samples, rng))
    return out


def _net(sources, seed=0, **kw):
    # Fixed initial weights without touching the global generator's state outside this block.
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return DeformationNetwork(DeformationConfig(n_parts=n_parts_of(sources), **{**SMALL, **kw}))


def _targets(b, n=96, seed=1):
    return torch.rand(b, n, 3, generator=torch.Generator().manual_seed(seed)) - 0.5


def test_mixed_3_and_16_parts_shapes_and_padding():
    db = _database()
    net = _net(db)
    ids = torch.tensor([0, 1, 3])  # 3, 16 and 3 parts in one batch
    batch = collate_sources([db[i] for i in ids.tolist()])
    out = net(_targets(3), ids, batch)
    assert out.params.shape == (3, 16, 6) and out.raw.shape == (3, 16, 6)
    assert out.deformed.shape == (3, 128, 3)
    pad = ~batch.part_mask
    assert torch.all(out.raw[pad] == 0)
    torch.testing.assert_close(out.params[pad], batch.default_params[pad], rtol=0, atol=0)
    # The pieces compose as documented.
    want = params_from_raw(batch, out.raw, float(net.alpha))
    torch.testing.assert_close(out.params, want)
    torch.testing.assert_close(out.deformed, deform_samples(batch, want))
    # Real parts do move (the network output is not trivially zero).
    assert float(out.raw.detach()[batch.part_mask].abs().mean()) > 1e-4


def test_gradients_reach_only_the_batch_parts_codes():
    db = _database()
    net = _net(db)
    ids = torch.tensor([0, 1])
    batch = collate_sources([db[0], db[1]])
    out = net(_targets(2), ids, batch)
    out.deformed.pow(2).sum().backward()
    part_grad = net.part_codes.weight.grad.abs().sum(1)
    offsets = np.cumsum([0] + list(n_parts_of(db)))
    used = np.zeros(len(part_grad), bool)
    used[offsets[0] : offsets[2]] = True  # all parts of sources 0 and 1
    assert torch.all(part_grad[torch.from_numpy(used)] > 0)
    assert torch.all(part_grad[torch.from_numpy(~used)] == 0)  # other sources' parts and the padding row
    assert float(part_grad[net.padding_part]) == 0.0
    src_grad = net.source_codes.weight.grad.abs().sum(1)
    assert torch.all(src_grad[:2] > 0) and torch.all(src_grad[2:] == 0)
    for name, p in net.encoder.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name


def test_deform_candidates_matches_repeated_forward():
    db = _database()
    net = _net(db).eval()
    target = _targets(1)
    ids = torch.tensor([2, 1, 0, 3])
    batch = collate_sources([db[i] for i in ids.tolist()])
    cand = net.deform_candidates(target[0], ids, batch)
    full = net(target.expand(4, -1, -1), ids, batch)
    torch.testing.assert_close(cand.params, full.params, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(cand.deformed, full.deformed, rtol=1e-5, atol=1e-6)
    assert cand.deformed.shape == (4, 128, 3)


def test_alpha_buffer_scales_the_change_and_is_saved():
    db = _database()
    net = _net(db, alpha=0.01)
    ids = torch.tensor([0, 2])
    batch = collate_sources([db[0], db[2]])
    x = _targets(2)
    small = net(x, ids, batch)
    net.set_alpha(0.02)
    big = net(x, ids, batch)
    torch.testing.assert_close(big.raw, small.raw)  # alpha acts after the network
    torch.testing.assert_close(
        big.params - batch.default_params, 2 * (small.params - batch.default_params), rtol=1e-3, atol=1e-6
    )
    assert float(net.state_dict()["alpha"]) == pytest.approx(0.02)
    with torch.no_grad():
        override = net(x, ids, batch, alpha=0.01)
    torch.testing.assert_close(override.params, small.params)


def test_mismatched_batch_and_config_round_trip():
    db = _database()
    net = _net(db)
    batch = collate_sources([db[0], db[1]])
    with pytest.raises(ValueError, match="part counts"):
        net(_targets(2), torch.tensor([1, 0]), batch)
    with pytest.raises(ValueError, match="0..3"):
        net(_targets(2), torch.tensor([0, 7]), batch)
    with pytest.raises(ValueError, match="source_ids"):
        net(_targets(2), torch.tensor([0]), batch)
    cfg = net.config
    assert config_from_mapping(DeformationConfig, cfg.to_dict()) == cfg
    with pytest.raises(InputError, match="unknown key 'depth'"):
        config_from_mapping(DeformationConfig, {**cfg.to_dict(), "depth": 3})


def test_paper_sized_network_runs():
    db = _database(parts=(3, 16), n_samples=256)
    net = DeformationNetwork(DeformationConfig(n_parts=n_parts_of(db)))  # 256/256/32, MLP 512-256-6
    out = net(_targets(2, n=512), torch.tensor([0, 1]), collate_sources(db))
    assert out.deformed.shape == (2, 256, 3)
    assert net.decoder[0].in_features == 256 + 256 + 32 and net.decoder[-1].out_features == 6
    assert any(isinstance(m, torch.nn.ReLU) for m in net.decoder)
