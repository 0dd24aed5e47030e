"""Pieces that cannot be objects of their own: thin floor-standing panels and unsupported pieces.

After clustering (:mod:`scan2cad_jrd.frontend.segment`) two kinds of cluster are left that no piece
of furniture makes alone:

* a *thin panel*: a vertical slab standing on the floor, at most a few centimetres thick across its
  footprint and clearly longer than thick, smaller than a wall strip. Next to an object it is that
  object's side panel or leg frame that the scan cut off (a table's side seen through a gap); on its
  own it is what the wall removal left of a wall the support stage did not find (on generated depth
  rooms: 6-9 cm thick, 0.2-0.7 m pieces at the true wall's position, exported as "tables");
* an *unsupported piece*: a cluster that starts above the floor with nothing under it. Nothing
  stands in the air, so it hangs from a neighbour (a table top's far edge, a chair's arm that fell
  apart from the chair); far from every neighbour it is left alone (a wall-mounted display).

:func:`merge_remnants` joins each such cluster to the nearest cluster with more points when one
lies within a distance; :func:`is_thin_panel` lets the object filter drop the panels left alone.

Points are in the gravity frame (Z up, floor at Z = 0, metres).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree

from scan2cad_jrd.geometry.footprint import principal_extents


@dataclass(frozen=True)
class RemnantConfig:
    """max_thickness : a thin panel's footprint is at most this thick across its principal axis (m);
    min_elongation : ... and its footprint at least this many times as long as thick;
    max_size : ... and its largest extent at most this (m; longer low strips are wall strips);
    max_bottom : a panel starts at most this high, an unsupported piece higher than this (m);
    distance : a remnant joins the nearest bigger cluster with a point within this (m; 0: no merge);
    max_share : ... that has at least 1 / max_share times its points (a chair seat by a table whose
        legs the scan lost stays a chair);
    eps : XY margin of the footprint searched for something under an unsupported piece (m);
    support_gap : a piece stands on what lies under its footprint at most this far below its bottom
        (m; a box on a desk whose bottom edge the scan missed);
    drop_panels : the object filter drops a thin panel that joined nothing."""

    max_thickness: float = 0.1
    min_elongation: float = 2.0
    max_size: float = 0.8
    max_bottom: float = 0.1
    distance: float = 0.25
    max_share: float = 0.5
    eps: float = 0.05
    support_gap: float = 0.1
    drop_panels: bool = True

    def __post_init__(self) -> None:
        if self.max_thickness < 0 or self.min_elongation < 1 or self.max_size < 0 or self.distance < 0 \
                or self.eps < 0 or not 0 < self.max_share <= 1 or self.support_gap < 0:
            raise ValueError(f"RemnantConfig out of range: {self}")


def is_thin_panel(points: np.ndarray, config: RemnantConfig = RemnantConfig()) -> bool:
    """Whether ``points`` (K, 3) form a thin floor-standing panel (see module doc and
    :class:`RemnantConfig`)."""
    if len(points) < 3 or config.max_thickness <= 0 or points[:, 2].min() > config.max_bottom:
        return False
    if float(np.ptp(points, axis=0).max()) > config.max_size:
        return False
    minor, major = principal_extents(points[:, :2])
    return minor <= config.max_thickness and major >= config.min_elongation * max(minor, 1e-9)


def is_unsupported(points: np.ndarray, others: np.ndarray, config: RemnantConfig = RemnantConfig()) -> bool:
    """Whether ``points`` (K, 3) start above ``config.max_bottom`` and stand on nothing: no point of
    ``others`` (M, 3: every other cluster) lies under their footprint (XY box grown by ``eps``) within
    ``support_gap`` below their bottom (a table's legs far under a piece of its top hold nothing)."""
    bottom = float(points[:, 2].min())
    if bottom <= config.max_bottom:
        return False
    lo, hi = points[:, :2].min(0) - config.eps, points[:, :2].max(0) + config.eps
    under = np.all((others[:, :2] >= lo) & (others[:, :2] <= hi), axis=1) & (others[:, 2] < bottom) \
        & (others[:, 2] >= bottom - config.support_gap)
    return not bool(under.any())


def merge_remnants(points: np.ndarray, instances: List[np.ndarray], config: RemnantConfig = RemnantConfig(),
                   can_join: Optional[Sequence[bool]] = None) -> Tuple[List[np.ndarray], int]:
    """Join each thin panel and unsupported piece among ``instances`` (index arrays into ``points``
    (N, 3)) to the nearest cluster with at least 1 / ``config.max_share`` times its points that has
    a point within ``config.distance`` of it; chains are followed (a piece into a piece that joined further). Returns ``(instances,
    number merged)``."""
    n = len(instances)
    if n < 2 or config.distance <= 0:
        return instances, 0
    sizes = np.array([len(i) for i in instances])
    owner = np.concatenate([np.full(s, k) for k, s in enumerate(sizes)])
    all_idx = np.concatenate(instances)
    tree = cKDTree(points[all_idx])
    target = np.arange(n)
    joinable = np.ones(n, bool) if can_join is None else np.asarray(can_join, bool)
    for a in np.argsort(sizes, kind="stable"):  # T clusters, T small: no hot path
        if not np.any(sizes * config.max_share >= sizes[a]):
            continue
        pts = points[instances[a]]
        others = points[all_idx[owner != a]]
        if not (is_thin_panel(pts, config) or is_unsupported(pts, others, config)):
            continue
        hits = tree.query_ball_point(pts, config.distance)
        near = np.unique(np.concatenate([np.asarray(h, np.int64) for h in hits])) if len(hits) else np.zeros(0, int)
        cand = np.unique(owner[near])
        cand = cand[(sizes[cand] * config.max_share >= sizes[a]) & joinable[cand]]
        if not len(cand):
            continue
        dist = [float(cKDTree(points[instances[b]]).query(pts, k=1)[0].min()) for b in cand]
        target[a] = int(cand[int(np.argmin(dist))])
    return join_by_target(instances, target)


def join_by_target(instances: List[np.ndarray], target: np.ndarray) -> Tuple[List[np.ndarray], int]:
    """Merge each of ``instances`` (index arrays) into the instance ``target`` (T,) int names for
    it (itself: stays), following chains (a piece into a piece that joined further). Returns the
    merged instances (sorted indices, in order of their first member) and how many were merged."""
    n = len(instances)
    root = np.asarray(target, np.int64).copy()
    for _ in range(n):
        root = target[root]
    groups: dict = {}
    for i, r in enumerate(root):
        groups.setdefault(int(r), []).append(instances[i])
    return [np.sort(np.concatenate(g)) for g in groups.values()], int(np.sum(root != np.arange(n)))


__all__ = ["RemnantConfig", "is_thin_panel", "is_unsupported", "merge_remnants", "join_by_target"]
