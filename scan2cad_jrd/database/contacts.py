"""The contact graph of a source and its contact-preserving parameter projection.

Two parts are in contact when their surfaces come within a tolerance. Each contact has a *joint
point* ``q`` (the centroid of the near-contact region: midpoints of probe points and their closest
points on the other part). Expressed in either part's box-local frame, ``u_a = (q - c_a) / h_a`` and
``u_b = (q - c_b) / h_b``; the contact is preserved when the joint moves the same with both parts:

    c'_a + h'_a * u_a == c'_b + h'_b * u_b          (3 linear equations per contact)

i.e. rows of ``A`` with ``A @ theta = 0`` for ``theta`` the flattened (P, 6) parameters. ``A`` holds
at the default parameters exactly, so it also constrains every parameter *change*. The projection
onto the null space of ``A`` (``N N^T`` from an SVD with a relative singular-value tolerance, which
absorbs numerically dependent rows) is what the deformation network's output is multiplied by.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from scipy.linalg import null_space

from scan2cad_jrd.database.proximity import Probes, near_pairs
from scan2cad_jrd.structures.cad_source import PartMesh


class Contacts(NamedTuple):
    """pairs : (C, 2) int64 touching parts ``i < j``; points : (C, 3) float64 joint points;
    gaps : (C,) float64 smallest surface distance of each pair."""

    pairs: np.ndarray
    points: np.ndarray
    gaps: np.ndarray


def find_contacts(parts: Sequence[PartMesh], probes: Probes, *, tolerance: float) -> Contacts:
    """Contact graph of ``parts`` from their ``probes`` (see :func:`proximity.make_probes`).

    Probes of either part within ``tolerance`` of the other's surface form the near-contact region
    (:func:`proximity.near_pairs`: each part is measured only against the probes inside the boxes of
    its connected pieces grown by ``tolerance``); its midpoint centroid is the joint.
    """
    near = near_pairs(parts, probes, tolerance)
    if len(near.probe) == 0:
        return Contacts(np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0))
    a = probes.owner[near.probe]
    b = near.other
    i, j = np.minimum(a, b), np.maximum(a, b)
    p = len(parts)
    key = i * p + j
    keys, inv = np.unique(key, return_inverse=True)
    mid = 0.5 * (probes.points[near.probe] + near.closest)
    count = np.bincount(inv, minlength=len(keys)).astype(np.float64)
    centroid = np.stack([np.bincount(inv, weights=mid[:, k], minlength=len(keys)) for k in range(3)], 1)
    gaps = np.full(len(keys), np.inf)
    np.minimum.at(gaps, inv, near.distance)
    pairs = np.stack([keys // p, keys % p], axis=1).astype(np.int64)
    return Contacts(pairs, centroid / count[:, None], gaps)


def contact_constraints(
    pairs: np.ndarray, points: np.ndarray, centers: np.ndarray, half_extents: np.ndarray
) -> np.ndarray:
    """(3C, 6P) float64 matrix ``A``; ``A @ theta = 0`` keeps every joint point together.

    pairs : (C, 2) int64; points : (C, 3) joint points; centers, half_extents : (P, 3) default boxes.
    Row ``3k + d`` reads ``c_a[d] + u_a[d] h_a[d] - c_b[d] - u_b[d] h_b[d]``.
    """
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) != len(pairs):
        raise ValueError(f"points must have shape ({len(pairs)}, 3), got {points.shape}")
    p = len(centers)
    c = len(pairs)
    a_mat = np.zeros((c, 3, 6 * p))
    ua = (points - centers[pairs[:, 0]]) / half_extents[pairs[:, 0]]
    ub = (points - centers[pairs[:, 1]]) / half_extents[pairs[:, 1]]
    rows = np.arange(c)[:, None]
    dims = np.arange(3)[None, :]
    pa, pb = 6 * pairs[:, :1], 6 * pairs[:, 1:]
    a_mat[rows, dims, pa + dims] += 1.0
    a_mat[rows, dims, pa + 3 + dims] += ua
    a_mat[rows, dims, pb + dims] -= 1.0
    a_mat[rows, dims, pb + 3 + dims] -= ub
    return a_mat.reshape(3 * c, 6 * p)


def nullspace_projection(a_mat: np.ndarray, n_params: int, *, rank_rtol: float = 1e-7) -> np.ndarray:
    """(n, n) float64 orthogonal projection ``N N^T`` onto the null space of ``a_mat`` ((R, n)).

    Singular values at or below ``rank_rtol * s_max`` are treated as zero (dependent rows);
    ``scipy.linalg.null_space`` gives the orthonormal basis N. With no rows the projection is the
    identity.
    """
    a_mat = np.asarray(a_mat, np.float64).reshape(-1, n_params)
    if len(a_mat) == 0:
        return np.eye(n_params)
    null = null_space(a_mat, rcond=rank_rtol)
    proj = null @ null.T
    return 0.5 * (proj + proj.T)


def joint_positions(
    params: np.ndarray, pairs: np.ndarray, points: np.ndarray, centers: np.ndarray, half_extents: np.ndarray
):
    """Where each joint goes under ``params`` ((..., P, 6)), once with part a and once with part b.

    Returns ``(with_a, with_b)``, each (..., C, 3) float64; they are equal for a contact-preserving change.
    """
    params = np.asarray(params, np.float64)
    ua = (points - centers[pairs[:, 0]]) / half_extents[pairs[:, 0]]
    ub = (points - centers[pairs[:, 1]]) / half_extents[pairs[:, 1]]
    with_a = params[..., pairs[:, 0], :3] + params[..., pairs[:, 0], 3:] * ua
    with_b = params[..., pairs[:, 1], :3] + params[..., pairs[:, 1], 3:] * ub
    return with_a, with_b
