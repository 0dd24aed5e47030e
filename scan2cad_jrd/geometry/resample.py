"""Resampling a point set to a given size: the one implementation of "take N of these points".

The rule (:func:`resample_indices`), for K points and a wanted count N:

* K >= N: N distinct points, ``rng.choice(K, N, replace=False)``; sorted (so the subset keeps the
  input order) unless ``sort=False``, which keeps the draw's random order.
* K < N and ``pad=True`` (the default, "resample to exactly N"): every point once, in input order,
  then N - K extra points drawn uniformly *with* replacement (``rng.choice(K, N - K)``). Padding
  never drops a point and adds no new positions; a point set padded this way has the same bounding
  box, so the canonical normalisation is unchanged.
* K <= N and ``pad=False`` ("at most N", thinning): all points as given, and the generator is not
  used at all.

``rng`` is a :class:`numpy.random.Generator` or a seed (``np.random.default_rng(rng)``); the draws
above are the only ones made, so callers that share a generator keep their stream.

:func:`random_subsets` draws an independent subset per row of a batch without a Python loop (argsort
of uniform keys).
"""
from __future__ import annotations

from typing import Union

import numpy as np

SeedLike = Union[int, np.random.Generator]


def resample_indices(k: int, n: int, rng: SeedLike, *, pad: bool = True, sort: bool = True) -> np.ndarray:
    """Indices into K points: (N,) int64 (or (K,) when ``pad=False`` and K <= N); see the module doc."""
    k, n = int(k), int(n)
    if k < 0 or n < 0:
        raise ValueError(f"point counts must be >= 0, got K={k}, N={n}")
    if k <= n and not pad:
        return np.arange(k, dtype=np.int64)
    if k == 0:
        raise ValueError(f"cannot resample an empty point set (K=0) to N={n} points")
    gen = np.random.default_rng(rng)
    if k >= n:
        idx = gen.choice(k, n, replace=False)
        return np.sort(idx) if sort else idx
    return np.concatenate([np.arange(k), gen.choice(k, n - k, replace=True)])


def resample(points: np.ndarray, n: int, rng: SeedLike, *, pad: bool = True, sort: bool = True) -> np.ndarray:
    """``points`` (K, ...) resampled to (N, ...) by :func:`resample_indices` (``pad=False``: at most
    N; when K <= N the array itself is returned). Works on any array indexed along its first axis."""
    pts = np.asarray(points)
    if pts.ndim == 0:
        raise ValueError("points must have at least one dimension (K, ...), got a scalar")
    if len(pts) <= int(n) and not pad:
        return pts
    return pts[resample_indices(len(pts), n, rng, pad=pad, sort=sort)]


def random_subsets(rng: np.random.Generator, count: int, k: int, n: int) -> np.ndarray:
    """(count, n) int64: per row an independent subset of ``n`` of ``k`` indices (n <= k), in random
    order. Uses ``rng.random((count, k))`` (argsort of uniform keys), nothing else."""
    if not 0 <= n <= k:
        raise ValueError(f"need 0 <= n <= k, got n={n}, k={k}")
    return np.argsort(rng.random((count, k)), axis=1)[:, :n]
