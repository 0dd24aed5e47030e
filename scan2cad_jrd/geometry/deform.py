"""Batched structure-aware box deformation (paper section 3.2).

Every part ``p`` of a source is an axis-aligned box with parameters ``(c_p, h_p)`` (centre,
half-extents). A surface sample with box-local coordinate ``u`` deforms to ``c'_p + h'_p ⊙ u``, so the
deformed shape is linear in the parameters. Changes of the parameters go through the source's
contact-preserving projection ``P`` (an orthogonal projection onto the null space of the contact
constraints): ``params = default + P · (α · raw)``.

All functions work on a padded :class:`~scan2cad_jrd.structures.SourceBatch` without a Python loop
over sources; padded parts keep their default ``(c = 0, h = 1)``.
"""
from __future__ import annotations

from typing import Union

import numpy as np
import torch

from scan2cad_jrd.structures.source_batch import SourceBatch

ArrayOrTensor = Union[np.ndarray, torch.Tensor]

DEFAULT_MIN_SCALE = 1e-2


def _check_params(batch: SourceBatch, params: torch.Tensor, name: str = "params") -> torch.Tensor:
    params = torch.as_tensor(params)
    want = (len(batch), batch.max_parts, 6)
    if tuple(params.shape) != want:
        raise ValueError(f"{name} must have shape (B, P, 6) = {want}, got {tuple(params.shape)}")
    if not params.is_floating_point():
        raise ValueError(f"{name} must be floating point, got {params.dtype} (shape {tuple(params.shape)})")
    return params


def deform_samples(batch: SourceBatch, params: torch.Tensor) -> torch.Tensor:
    """Deform the surface samples of every source of ``batch``.

    batch : B sources with S samples each; params : (B, P, 6) ``(c, h)`` per part.
    Returns (B, S, 3): ``c'[part] + h'[part] * samples_local``; differentiable in ``params``.
    """
    params = _check_params(batch, params)
    idx = batch.sample_part.to(params.device)[..., None].expand(-1, -1, 6)
    per_sample = torch.gather(params, 1, idx)  # (B, S, 6)
    local = batch.samples_local.to(device=params.device, dtype=params.dtype)
    return per_sample[..., :3] + per_sample[..., 3:] * local


def deform_points(local: ArrayOrTensor, part_index: ArrayOrTensor, params: ArrayOrTensor) -> ArrayOrTensor:
    """Deform the box-local points of one source (e.g. mesh vertices for export).

    local : (V, 3) box-local coordinates; part_index : (V,) int part of each point;
    params : (P, 6) ``(c, h)`` per part. Returns (V, 3), a numpy array for numpy ``params`` and a
    tensor (differentiable in ``params``) for a tensor.
    """
    if isinstance(params, torch.Tensor):
        local_a = torch.as_tensor(local, dtype=params.dtype, device=params.device)
        part_a = torch.as_tensor(part_index, device=params.device)
    else:
        params = np.asarray(params, dtype=np.float64)
        local_a = np.asarray(local, dtype=np.float64)
        part_a = np.asarray(part_index)
    ls, ps, qs = tuple(local_a.shape), tuple(part_a.shape), tuple(params.shape)
    if len(ls) != 2 or ls[1] != 3 or ps != (ls[0],) or len(qs) != 2 or qs[1] != 6:
        raise ValueError(f"need local (V, 3), part_index (V,), params (P, 6); got {ls}, {ps}, {qs}")
    if ls[0]:
        lo, hi = int(part_a.min()), int(part_a.max())
        if lo < 0 or hi >= qs[0]:
            raise ValueError(f"part_index must lie in 0..{qs[0] - 1}, got {lo}..{hi}")
    per_point = params[part_a]
    return per_point[:, :3] + per_point[:, 3:] * local_a


def apply_projection(batch: SourceBatch, delta: torch.Tensor) -> torch.Tensor:
    """Project a parameter change onto each source's contact-preserving subspace.

    delta : (B, P, 6). Returns (B, P, 6) ``unflatten(projection @ flatten(delta))``; padded parts get 0
    (the projection is zero on their rows and columns).
    """
    delta = _check_params(batch, delta, "delta")
    b, p, _ = delta.shape
    proj = batch.projection.to(device=delta.device, dtype=delta.dtype)
    flat = delta.reshape(b, 6 * p, 1)
    return torch.bmm(proj, flat).reshape(b, p, 6)


def unclamped_params(batch: SourceBatch, raw: torch.Tensor, alpha: float) -> torch.Tensor:
    """(B, P, 6) ``default + P · (alpha · raw)`` before the half-extents are kept positive."""
    raw = _check_params(batch, raw, "raw")
    default = batch.default_params.to(device=raw.device, dtype=raw.dtype)
    params = default + apply_projection(batch, alpha * raw)
    mask = batch.part_mask.to(raw.device)[..., None]
    return torch.where(mask, params, default)


def params_from_raw(
    batch: SourceBatch, raw: torch.Tensor, alpha: float, min_scale: float = DEFAULT_MIN_SCALE
) -> torch.Tensor:
    """The paper's parameterisation: ``default + P · (alpha · raw)``, half-extents kept positive.

    batch : B sources padded to P parts; raw : (B, P, 6) unconstrained change (network output or DO
    variable); alpha : scale of the change. Each half-extent is clamped to at least
    ``min_scale * default half-extent`` (its gradient is 0 while clamped). Padded parts stay at their
    defaults whatever ``raw`` holds there. Returns (B, P, 6).

    The projection keeps contacts exactly; the clamp acts after it, so a clamped part can move its
    faces (and a contact on them) by at most the clamped amount. It only happens when a change
    shrinks a half-extent by more than ``1 - min_scale`` (99 %) of its default, i.e. a projected raw
    change below ``-(1 - min_scale) * h / alpha`` (about ``-10 h`` for ``alpha = 0.1``): thin parts are
    the ones at risk. :func:`count_clamped` measures how often it happens (the DF pre-training log
    records the fraction per step).
    """
    params = unclamped_params(batch, raw, alpha)
    default_h = batch.default_params[..., 3:].to(device=params.device, dtype=params.dtype)
    h = torch.maximum(params[..., 3:], min_scale * default_h)
    return torch.cat([params[..., :3], h], dim=-1)


def count_clamped(batch: SourceBatch, raw: torch.Tensor, alpha: float, min_scale: float = DEFAULT_MIN_SCALE) -> torch.Tensor:
    """(B,) int64: how many half-extents of each source :func:`params_from_raw` clamps."""
    with torch.no_grad():
        params = unclamped_params(batch, raw, alpha)
        default_h = batch.default_params[..., 3:].to(device=params.device, dtype=params.dtype)
        clamped = (params[..., 3:] < min_scale * default_h) & batch.part_mask.to(params.device)[..., None]
        return clamped.sum(dim=(1, 2))


def take_sources(batch: SourceBatch, index, trim: bool = True) -> SourceBatch:
    """The sub-batch ``batch[index]`` (index: (K,) int64 tensor/array, repeats allowed).

    With ``trim`` the part padding is cut to the largest part count among the chosen sources.
    """
    index = torch.as_tensor(index, dtype=torch.int64, device=batch.samples.device)
    if index.ndim != 1:
        raise ValueError(f"index must have shape (K,), got {tuple(index.shape)}")
    if len(index) and (int(index.min()) < 0 or int(index.max()) >= len(batch)):
        raise ValueError(f"index must lie in 0..{len(batch) - 1}")
    fields = {k: v.index_select(0, index) for k, v in batch.__dict__.items()}
    if trim and len(index):
        p = int(fields["n_parts"].max())
        if p < batch.max_parts:
            fields["default_params"] = fields["default_params"][:, :p].contiguous()
            fields["part_mask"] = fields["part_mask"][:, :p].contiguous()
            fields["projection"] = fields["projection"][:, : 6 * p, : 6 * p].contiguous()
            fields["adjacency"] = fields["adjacency"][:, :p, :p].contiguous()
            fields["part_samples"] = fields["part_samples"][:, :p].contiguous()
    return SourceBatch(**fields)


__all__ = [
    "deform_samples",
    "deform_points",
    "apply_projection",
    "unclamped_params",
    "params_from_raw",
    "count_clamped",
    "take_sources",
    "DEFAULT_MIN_SCALE",
]
