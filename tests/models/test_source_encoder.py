"""The source encoder (amortised source codes): shapes, masking, batch/permutation independence,
per-part samples kept through thinning, encoder-mode networks and their file round trip."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from scan2cad_jrd.geometry.deform import take_sources
from scan2cad_jrd.models.deformation import DeformationConfig, DeformationNetwork
from scan2cad_jrd.models.inference import SourceIndex, deform, retrieve, subsample_geometry
from scan2cad_jrd.models.joint_model import (
    JointModel,
    RetrievalConfig,
    load_joint_model,
    model_source_indices,
    save_joint_model,
)
from scan2cad_jrd.models.source_encoder import SourceEncoder, SourceEncoderConfig
from scan2cad_jrd.structures.source_batch import PART_SAMPLES, collate_sources, part_sample_grid
from scan2cad_jrd.training.sampling import box_source_geometry

ENC = SourceEncoderConfig(point_widths=(16, 32), part_width=24, rounds=2, head=(32,))
SMALL = dict(encoder_widths=(16, 32, 64), encoder_head=(64,), target_dim=32, source_dim=24, part_dim=8, hidden=(48, 32))


@pytest.fixture(autouse=True)
def _one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _sources(parts=(3, 7, 5, 2), n_samples=160, seed=0):
    """Box sources with a chain contact graph (part i touches part i+1)."""
    rng = np.random.default_rng(seed)
    out = []
    for p in parts:
        g = box_source_geometry(rng.uniform(-0.3, 0.3, (p, 3)), rng.uniform(0.05, 0.2, (p, 3)), n_samples, rng)
        out.append(dataclasses.replace(g, contacts=np.stack([np.arange(p - 1), np.arange(1, p)], 1)))
    return out


def _encoder(seed=0, part_dim=8):
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return SourceEncoder(ENC, global_dim=24, part_dim=part_dim).eval()


def test_part_sample_grid_picks_evenly_inside_each_part_and_handles_small_and_empty_parts():
    local = np.arange(30, dtype=np.float32)[:, None].repeat(3, 1)
    part = np.array([1] * 10 + [0] * 18 + [1] * 2)  # part 0: 18 samples, part 1: 12, part 2: none
    grid = part_sample_grid(local, part, 3, k=6)
    assert grid.shape == (3, 6, 3)
    # part 0's samples are rows 10..27 in order: every third one
    assert grid[0, :, 0].tolist() == [10, 13, 16, 19, 22, 25]
    assert set(grid[1, :, 0].tolist()) <= set(range(10)) | {28, 29} and grid[1, 0, 0] == 0
    assert np.all(grid[2] == 0)
    few = part_sample_grid(local[:2], np.array([0, 0]), 1, k=5)  # fewer than k: repeated
    assert few[0, :, 0].tolist() == [0, 0, 0, 1, 1]


def test_forward_shapes_and_padded_parts_are_zero():
    srcs = _sources()
    batch = collate_sources(srcs)
    codes = _encoder()(batch)
    assert codes.global_code.shape == (4, 24) and codes.part_codes.shape == (4, 7, 8)
    assert torch.all(codes.part_codes[~batch.part_mask] == 0)
    assert batch.adjacency.shape == (4, 7, 7) and batch.part_samples.shape == (4, 7, PART_SAMPLES, 3)
    assert torch.equal(batch.adjacency, batch.adjacency.transpose(1, 2))
    assert int(batch.adjacency[1].sum()) == 2 * 6 and not batch.adjacency[0, 3:].any()


def test_extra_masked_parts_do_not_change_a_sources_codes():
    srcs = _sources()
    enc = _encoder()
    with torch.no_grad():
        tight = enc(collate_sources(srcs))
        padded = enc(collate_sources(srcs, max_parts=16))
    torch.testing.assert_close(padded.global_code, tight.global_code, rtol=0, atol=1e-6)
    torch.testing.assert_close(padded.part_codes[:, :7], tight.part_codes, rtol=0, atol=1e-6)
    assert torch.all(padded.part_codes[:, 7:] == 0)


def test_codes_do_not_depend_on_the_batch_order_or_company():
    srcs = _sources()
    enc = _encoder()
    perm = [2, 0, 3, 1]
    with torch.no_grad():
        ref = enc(collate_sources(srcs))
        shuffled = enc(collate_sources([srcs[i] for i in perm]))
        alone = enc(collate_sources([srcs[1]]))
    torch.testing.assert_close(shuffled.global_code, ref.global_code[perm], rtol=0, atol=1e-6)
    p = shuffled.part_codes.shape[1]
    torch.testing.assert_close(shuffled.part_codes, ref.part_codes[perm][:, :p], rtol=0, atol=1e-6)
    torch.testing.assert_close(alone.global_code[0], ref.global_code[1], rtol=0, atol=1e-6)


def test_contacts_and_geometry_reach_the_codes():
    srcs = _sources()
    enc = _encoder()
    no_contacts = [dataclasses.replace(g, contacts=None) for g in srcs]
    moved = [dataclasses.replace(srcs[0], default_params=srcs[0].default_params + np.float32([0.1, 0, 0, 0, 0, 0]))]
    with torch.no_grad():
        a = enc(collate_sources(srcs)).global_code
        b = enc(collate_sources(no_contacts)).global_code
        c = enc(collate_sources(moved)).global_code
    assert (a[1:] - b[1:]).abs().max() > 1e-4  # multi-part sources: the graph matters
    assert (a[0] - c[0]).abs().max() > 1e-4  # the box positions matter


def test_thinned_sources_keep_their_encoder_input():
    g = _sources()[1]
    thin = subsample_geometry(g, 40)
    assert len(thin.samples) == 40 and np.array_equal(thin.part_samples, g.part_samples)
    assert np.array_equal(thin.contacts, g.contacts)


def test_scale_encoder_starts_at_half_like_the_table():
    enc = SourceEncoder(ENC, global_dim=24, zero_init=True)
    out = enc(collate_sources(_sources()))
    assert out.part_codes is None and torch.all(out.global_code == 0)


def _encoder_model(seed=0):
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        rc = RetrievalConfig(dim=24, n_points=64, encoder_widths=(16, 32, 64), encoder_head=(64,))
        dc = DeformationConfig(n_parts=(), source_codes="encoder", source_encoder=ENC, **SMALL)
        return JointModel(rc, dc, "")


def test_encoder_network_deforms_any_sources_and_config_is_checked():
    srcs = _sources()
    net = DeformationNetwork(DeformationConfig(n_parts=(), source_codes="encoder", source_encoder=ENC, **SMALL))
    assert not hasattr(net, "source_codes") and not hasattr(net, "part_codes")
    batch = collate_sources(srcs)
    out = net(torch.rand(4, 50, 3) - 0.5, torch.arange(4), batch)
    assert out.params.shape == (4, 7, 6) and torch.all(out.raw[~batch.part_mask] == 0)
    with pytest.raises(ValueError, match="n_parts must be empty"):
        DeformationConfig(n_parts=(3,), source_codes="encoder")
    with pytest.raises(ValueError, match="source_codes must be one of"):
        DeformationConfig(n_parts=(3,), source_codes="table")


class _Db:
    """The piece of SourceDatabase that model_source_indices reads."""

    def __init__(self, geoms, ids):
        self._g, self.ids, self.checksum, self.path = geoms, ids, "x", "mem.h5"

    def __len__(self):
        return len(self._g)

    def geometry(self, i):
        return self._g[i]


def test_encoder_model_save_load_roundtrip_serves_any_database(tmp_path):
    srcs = _sources()
    model = _encoder_model(seed=3).eval()
    path = save_joint_model(tmp_path / "enc.safetensors", model, {"source_ids": '["a", "b"]'})
    loaded = load_joint_model(path).eval()
    assert loaded.encodes_sources and loaded.n_sources == 0
    targets = torch.rand(5, 80, 3, generator=torch.Generator().manual_seed(2)) - 0.5
    for geoms in (srcs, _sources(parts=(4, 2, 9), seed=5)):  # two different "databases"
        ia, ib = SourceIndex.from_geometries(geoms, 64), SourceIndex.from_geometries(geoms, 64)
        a, b = retrieve(model, ia, targets, k=2), retrieve(loaded, ib, targets, k=2)
        assert torch.equal(a.ids, b.ids) and ia.scales.shape == (len(geoms), 24)
        torch.testing.assert_close(a.distance2, b.distance2, rtol=0, atol=1e-6)
        da, db = deform(model, ia, targets, a.ids[:, 0]), deform(loaded, ib, targets, a.ids[:, 0])
        torch.testing.assert_close(da.deformed, db.deformed, rtol=0, atol=1e-6)
        assert model_source_indices(path, _Db(geoms, [f"s{i}" for i in range(len(geoms))])) == list(range(len(geoms)))


def test_index_scales_match_encoding_each_source_alone():
    srcs = _sources()
    model = _encoder_model().eval()
    index = SourceIndex.from_geometries(srcs, 64)
    index.refresh_centers(model)
    one = take_sources(index.batch, torch.tensor([2]))
    with torch.no_grad():
        alone = model.retrieval.source_scales(torch.tensor([2]), one)
    torch.testing.assert_close(index.scales[2:3], alone, rtol=0, atol=1e-6)
