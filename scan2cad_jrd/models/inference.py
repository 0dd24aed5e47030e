"""Inference with a :class:`~scan2cad_jrd.models.joint_model.JointModel`: retrieve, then deform.

A :class:`SourceIndex` is the source database prepared for one model: all sources as one padded
:class:`SourceBatch`, the fixed subsample of each source's default shape that E_R sees, and the cached
retrieval centres ``c_s = E_R(s)``, egocentric scales and the augmented index rows
(:mod:`scan2cad_jrd.models.mips`; computed with :meth:`SourceIndex.refresh_centers` or attached from a
stored index, :mod:`scan2cad_jrd.models.index_store`). Retrieval is exact MIPS: one matrix product
per chunk of targets, then an exact re-rank of a shortlist. Everything is batched over targets and
candidates, the point networks in chunks of at most ``NETWORK_CHUNK_POINTS`` points (:func:`network_chunk`:
2 clouds of 2048 points, 4 of 1024): on a CPU larger chunks are slower per cloud, their activations
leave the caches (one thread, bundled model: the deformation of a 2048-point cloud 5.2 ms in chunks of
4, 9.6 ms in chunks of 16; its target encoder alone 3.3 ms in chunks of 1-4, 8.8 ms at 16, 12.3 ms at
64). Results do not depend on the chunk (the encoders normalise each cloud on its own).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple, Optional, Protocol, Sequence, runtime_checkable

import numpy as np
import torch

from scan2cad_jrd.geometry.deform import take_sources
from scan2cad_jrd.models.image_encoder import images_to_tensor
from scan2cad_jrd.models.mips import search, source_vectors
from scan2cad_jrd.structures.source_batch import SourceBatch, SourceGeometry, collate_sources


#: the most points one forward pass of a point network takes at inference (see the module docstring)
NETWORK_CHUNK_POINTS = 4096
#: clouds per forward pass of an image network
IMAGE_CHUNK = 16


DECODE_CHUNK = 256  # pairs per decoding pass of already encoded targets (:func:`deform` with owner)


def network_chunk(inputs, chunk: Optional[int] = None) -> int:
    """Clouds per forward pass for ``inputs`` ((B, N, 3) points: ``NETWORK_CHUNK_POINTS // N``, at
    least 1; anything else, e.g. images: ``IMAGE_CHUNK``), or ``chunk`` when given."""
    if chunk is not None:
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        return int(chunk)
    shape = tuple(getattr(inputs, "shape", ()))
    if len(shape) == 3 and shape[2] == 3 and shape[1] > 0:
        return max(1, NETWORK_CHUNK_POINTS // int(shape[1]))
    return IMAGE_CHUNK


def _numpy(x) -> np.ndarray:
    """Tensor or array -> contiguous float32 numpy array (on the CPU)."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(x, dtype=np.float32)


def target_kind(model) -> str:
    """"points" or "image": what ``model`` (a joint model, or anything with its two modules) encodes."""
    return getattr(model, "target_kind", "points")


def target_tensor(model, targets, device) -> torch.Tensor:
    """What the model's target encoders take: (T, N, 3) float32 points, or for an image model
    (T, H, W, 3) uint8 renders -> (T, 3, H, W) float32 in [0, 1] (a float tensor passes as it is)."""
    if target_kind(model) == "image":
        return images_to_tensor(targets).to(device)
    return torch.from_numpy(_numpy(targets)).to(device)


def subsample_fixed(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(B, S, 3) -> (B, n, 3): the same seeded subset of indices for every cloud (S >= n), or the
    clouds repeated cyclically when S < n."""
    s = points.shape[1]
    if s >= n:
        idx = np.sort(np.random.default_rng(seed).choice(s, n, replace=False))
    else:
        idx = np.arange(n) % s
    return points[:, idx]


def subsample_geometry(geometry: SourceGeometry, n: int, seed: int = 0) -> SourceGeometry:
    """The same source with a seeded subset of ``n`` of its samples (all when it has <= n)."""
    s = len(geometry.samples)
    if s <= n:
        return geometry
    idx = np.sort(np.random.default_rng(seed).choice(s, n, replace=False))
    # replace keeps the contacts and the encoder's per-part samples of the whole source
    return dataclasses.replace(geometry, samples=geometry.samples[idx], sample_part=geometry.sample_part[idx])


@dataclass
class SourceIndex:
    """Sources prepared for a model.

    batch : all N sources padded (:class:`SourceBatch`); retrieval_points : (N, n, 3) float32 what E_R
    sees of each source; centers : (N, D) float32 cached E_R centres (None until computed);
    scales : (N, D) float32 cached egocentric scales of a model with a source encoder (None for
    auto-decoder models, whose scales are their table, live in training);
    vectors : (N, 2D+1) float32 the augmented MIPS rows of the centres and the scales at the last
    refresh (:func:`~scan2cad_jrd.models.mips.source_vectors`; None until computed);
    search_scales : (N, D) float32 the scales ``vectors`` were made with (the table's rows for an
    auto-decoder model);
    approximate : None (exact search over all sources), or a :class:`Shortlister` (e.g. a
    :class:`~scan2cad_jrd.models.faiss_index.FaissIndex` of these sources) whose candidates
    :func:`retrieve` re-ranks exactly instead of searching every source.
    """

    batch: SourceBatch
    retrieval_points: torch.Tensor
    centers: torch.Tensor = None
    scales: torch.Tensor = None
    vectors: torch.Tensor = None
    search_scales: torch.Tensor = None
    approximate: Optional["Shortlister"] = None

    def __len__(self) -> int:
        return len(self.batch)

    @property
    def device(self) -> torch.device:
        return self.retrieval_points.device

    def to(self, device) -> "SourceIndex":
        """Move the index to ``device`` in place (and return it)."""
        self.batch = self.batch.to(device)
        self.retrieval_points = self.retrieval_points.to(device)
        if self.centers is not None:
            self.centers = self.centers.to(device)
        for name in ("scales", "vectors", "search_scales"):
            if getattr(self, name) is not None:
                setattr(self, name, getattr(self, name).to(device))
        return self

    @classmethod
    def from_geometries(cls, geometries: Sequence[SourceGeometry], n_retrieval_points: int,
                        n_samples: int = 0) -> "SourceIndex":
        """Index of ``geometries``; ``n_samples`` > 0 keeps a fixed seeded subset of each source's
        samples (training uses fewer samples for speed; the deformation is per sample, so a subset
        deforms exactly like the whole)."""
        if n_samples > 0:
            geometries = [subsample_geometry(g, n_samples) for g in geometries]
        batch = collate_sources(geometries)
        pts = subsample_fixed(batch.samples.numpy(), n_retrieval_points)
        return cls(batch=batch, retrieval_points=torch.from_numpy(np.ascontiguousarray(pts)))

    @torch.no_grad()
    def refresh_centers(self, model, chunk: Optional[int] = None) -> torch.Tensor:
        """Recompute ``centers`` with the model's E_R (and, for a source encoder, ``scales``; no
        gradient) and the MIPS rows ``vectors``, and return the centres."""
        emb = source_embeddings(model, self.retrieval_points, self.batch, torch.arange(len(self), device=self.device),
                                chunk)
        self.centers = emb.centers
        self.scales = emb.scales if model.retrieval.encodes_sources else None
        self.attach(emb)
        return self.centers

    def attach(self, emb: "SourceEmbeddings") -> None:
        """Use ``emb`` (computed for these sources, in this order) for retrieval."""
        if len(emb.centers) != len(self):
            raise ValueError(f"embeddings of {len(emb.centers)} sources for an index of {len(self)}")
        self.centers = emb.centers
        self.search_scales = emb.scales
        self.vectors = emb.vectors


@runtime_checkable
class Shortlister(Protocol):
    """An approximate index over the sources of a :class:`SourceIndex`."""

    def candidates(self, emb: torch.Tensor) -> torch.Tensor:
        """(B, D) target embeddings -> (B, M) int64 candidate source indices (-1: none)."""
        ...


class SourceEmbeddings(NamedTuple):
    """What retrieval needs of N sources: centers, scales (N, D) float32 and the augmented rows
    vectors (N, 2D+1) float32 (any array-like torch accepts; a stored index hands memory-mapped ones)."""

    centers: torch.Tensor
    scales: torch.Tensor
    vectors: torch.Tensor


@torch.no_grad()
def source_embeddings(model, retrieval_points: torch.Tensor, batch: SourceBatch, model_ids: torch.Tensor,
                      chunk: Optional[int] = None) -> SourceEmbeddings:
    """The :class:`SourceEmbeddings` of the sources of ``batch`` (B sources, ``retrieval_points``
    (B, n, 3) what E_R sees of them, ``model_ids`` (B,) int64 their model source indices: the rows
    of an auto-decoder's scale table), in chunks of ``chunk`` sources (default :func:`network_chunk`)."""
    enc = model.retrieval
    chunk = network_chunk(retrieval_points, chunk)
    centers, scales = [], []
    for i in range(0, len(retrieval_points), chunk):
        ids = model_ids[i:i + chunk]
        centers.append(enc.embed(retrieval_points[i:i + chunk]))
        if enc.encodes_sources:
            scales.append(enc.source_scales(ids, take_sources(batch, torch.arange(i, i + len(ids), device=ids.device))))
        else:
            scales.append(enc.scales(ids))
    c, v = torch.cat(centers), torch.cat(scales)
    return SourceEmbeddings(c, v, source_vectors(c, v))


class Retrieval(NamedTuple):
    """ids : (T, k) int64 source indices, nearest first (-1: padding); distance2 : (T, k) their
    squared distances (inf for padding)."""

    ids: torch.Tensor
    distance2: torch.Tensor


class Deformed(NamedTuple):
    """params : (T, P, 6); raw : (T, P, 6); deformed : (T, S, 3); source_ids : (T,)."""

    params: torch.Tensor
    raw: torch.Tensor
    deformed: torch.Tensor
    source_ids: torch.Tensor


@torch.no_grad()
def retrieve(model, index: SourceIndex, targets: torch.Tensor, k: int = 5, chunk: Optional[int] = None,
             candidates: torch.Tensor = None, allowed: torch.Tensor = None) -> Retrieval:
    """Top-``k`` sources by egocentric distance for each target (exact MIPS,
    :func:`~scan2cad_jrd.models.mips.search`). targets : (T, N, 3) canonical; candidates : (T, M)
    int64 a shortlist per target (e.g. from an approximate index; -1 = none) re-ranked exactly
    instead of searching all sources (default: ``index.approximate``'s, when it has one; a target
    whose shortlist holds fewer than ``k`` of its allowed sources, e.g. of a rare category, is
    searched exactly); allowed : (T, N_sources) bool the sources each target may retrieve (a row
    with fewer than ``k`` is padded with id -1, distance inf). An image model takes (T, H, W, 3)
    uint8 images as ``targets`` (:func:`target_tensor`)."""
    if index.vectors is None:
        index.refresh_centers(model)
    if target_kind(model) == "image":
        pts = target_tensor(model, targets, index.device)
    else:
        n = model.retrieval_config.n_points
        pts = torch.from_numpy(subsample_fixed(_numpy(targets), n, seed=1)).to(index.device)
    chunk = network_chunk(pts, chunk)
    emb = torch.cat([model.retrieval.embed_target(pts[i:i + chunk]) for i in range(0, len(pts), chunk)]) if len(pts) \
        else torch.zeros(0, index.centers.shape[1])
    k = min(k, len(index))
    approximate = candidates is None and index.approximate is not None and len(emb) > 0
    if approximate:
        candidates = index.approximate.candidates(emb)
    hits = search(emb, index.vectors, index.centers, index.search_scales, k, candidates=candidates, allowed=allowed)
    if approximate:
        hits = _exact_where_short(emb, index, k, allowed, hits)
    return Retrieval(hits.ids, hits.distance2)


def _exact_where_short(emb: torch.Tensor, index: SourceIndex, k: int, allowed, hits):
    """``hits`` (from a shortlist) with the rows that found fewer than min(k, allowed sources)
    sources redone by the exact search."""
    ids, d2 = hits.ids, hits.distance2
    if ids.shape[1] < k:  # a shortlist shorter than k
        pad = k - ids.shape[1]
        ids = torch.cat([ids, torch.full((len(ids), pad), -1, dtype=ids.dtype)], 1)
        d2 = torch.cat([d2, torch.full((len(d2), pad), float("inf"), dtype=d2.dtype)], 1)
    want = torch.full((len(ids),), k) if allowed is None else allowed.sum(1).clamp_max(k)
    short = torch.nonzero((ids >= 0).sum(1) < want).flatten()
    if len(short):
        redo = search(emb[short], index.vectors, index.centers, index.search_scales, k,
                      allowed=None if allowed is None else allowed[short])
        ids, d2 = ids.clone(), d2.clone()
        ids[short], d2[short] = redo.ids, redo.distance2
    return type(hits)(ids, d2)


@torch.no_grad()
def deform(model, index: SourceIndex, targets: torch.Tensor, source_ids: torch.Tensor,
           chunk: Optional[int] = None, owner: Optional[torch.Tensor] = None) -> Deformed:
    """Deform source ``source_ids[t]`` towards target ``t`` (T pairs). targets : (T, N, 3) (an image
    model: (T, H, W, 3) uint8 images). ``owner`` (B,) int64: B pairs instead, source
    ``source_ids[b]`` towards target ``owner[b]`` of E targets, each target encoded once (several
    sources towards one target cost one encoding)."""
    targets = target_tensor(model, targets, index.device)
    source_ids = torch.as_tensor(source_ids, dtype=torch.int64, device=index.device)
    chunk = network_chunk(targets, chunk)
    codes = None
    if owner is not None:
        owner = torch.as_tensor(owner, dtype=torch.int64, device=index.device)
        if owner.shape != source_ids.shape or (len(owner) and (int(owner.min()) < 0 or int(owner.max()) >= len(targets))):
            raise ValueError(f"owner must have shape {tuple(source_ids.shape)} and index the {len(targets)} targets")
        codes = torch.cat([model.deformation.encode_target(targets[i:i + chunk]) for i in range(0, len(targets), chunk)]) \
            if len(targets) else torch.zeros((0, 0))
    out_p, out_r, out_d = [], [], []
    step = chunk if codes is None else max(chunk, DECODE_CHUNK)  # decoding alone holds no target clouds
    for i in range(0, len(source_ids), step):
        ids = source_ids[i:i + step]
        sub = take_sources(index.batch, ids, trim=False)
        if codes is None:
            o = model.deformation(targets[i:i + chunk], ids, sub)
        else:
            o = model.deformation.decode(codes.index_select(0, owner[i:i + step]), ids, sub)
        out_p.append(o.params)
        out_r.append(o.raw)
        out_d.append(o.deformed)
    return Deformed(torch.cat(out_p), torch.cat(out_r), torch.cat(out_d), source_ids)
