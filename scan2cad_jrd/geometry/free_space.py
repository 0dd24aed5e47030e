"""Free space seen by a sensor: depth maps of observed points and the violations of a shape.

A depth sensor at ``c`` that returned a point ``p`` saw through every point of the segment
``c → p``: a shape may not occupy it. For each viewpoint, :func:`build_depth_maps` bins the observed
points of an object into a small pinhole image looking from the viewpoint at the points' centre
(bins ``bin_size`` wide at that distance) and keeps, per bin, the nearest depth of the points in
its 3x3 neighbourhood of bins: a bin straddling a depth edge (a thin leg in front of a shelf, the
rim of a table top) may hold returns of the far side only, and a hole in the returns (sensor
dropout) or the ring just outside the silhouette has none; the neighbourhood gives them the near
side's depth. :func:`free_space_violation` projects shape samples into the maps
and returns, per sample, how far it lies *in front of* the observed surface beyond ``margin``
(0 behind it, outside every map, or behind the viewpoint); it carries gradient to the samples
(through their depth along the view axis), so it can push a fitted shape back out of the seen space.

The maps are conservative: the nearest depth of a bin and of its neighbours is never farther than
the surface the sensor saw there, so a shape lying on or behind the observed surface has no
violation (up to ``margin``, which covers sensor noise and the depth change across one bin).

Camera frame: x right, y down, z forward (the project's pinhole convention). Batched: maps of T
objects with up to V views each are padded to (T, V) and their bins concatenated into one buffer;
the samples of B shapes, each belonging to one object, are tested in one pass.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional, Sequence

import numpy as np
import torch
from scipy.ndimage import minimum_filter

from scan2cad_jrd.structures._checks import as_array


@dataclass(frozen=True)
class DepthMapConfig:
    """bin_size : bin width at the points' distance (units of the points; canonical objects have a
    unit diagonal, so 0.02 = 2 % of the object); margin : a sample counts as in front only when it is
    nearer than the observed depth by more than this; max_bins : largest image side (the bins grow
    when the points would need more); neighbourhood : each bin keeps the nearest depth of the
    ``neighbourhood`` x ``neighbourhood`` bins around it (1: its own only)."""

    bin_size: float = 0.02
    margin: float = 0.03
    max_bins: int = 160
    neighbourhood: int = 3

    def __post_init__(self) -> None:
        if not (self.bin_size > 0 and self.margin >= 0 and self.max_bins >= 4 and self.neighbourhood >= 1):
            raise ValueError(f"need bin_size > 0, margin >= 0, max_bins >= 4, neighbourhood >= 1; got {self}")


class DepthMaps(NamedTuple):
    """Depth maps of T objects, up to V views each (padded; ``valid`` marks the real ones).

    rotation : (T, V, 3, 3) float32 camera-from-world rotation (rows: right, down, forward);
    center : (T, V, 3) float32 viewpoints; focal : (T, V) float32 bins per unit of x/z;
    offset : (T, V, 2) float32 bin coordinate of x/z = y/z = 0; size : (T, V, 2) int64 (width, height);
    start : (T, V) int64 first bin of each map in ``depth``; depth : (M,) float32 nearest observed
    depth per bin (inf: nothing seen); valid : (T, V) bool; margin : see :class:`DepthMapConfig`.
    """

    rotation: torch.Tensor
    center: torch.Tensor
    focal: torch.Tensor
    offset: torch.Tensor
    size: torch.Tensor
    start: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    margin: float


def look_at_rotation(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) float64 camera-from-world rotation of a camera at ``center`` looking at ``target``
    with +Z up (rows right, down, forward; a camera looking straight down gets right = +X)."""
    f = np.asarray(target, np.float64) - np.asarray(center, np.float64)
    n = np.linalg.norm(f)
    if not n > 0:
        raise ValueError("the viewpoint coincides with the points' centre")
    f = f / n
    right = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return np.stack([right, down, f])


def _one_map(points: np.ndarray, center: np.ndarray, config: DepthMapConfig):
    target = (points.min(0) + points.max(0)) / 2
    rot = look_at_rotation(center, target)
    cam = (points - center) @ rot.T
    cam = cam[cam[:, 2] > 1e-9]
    dist = float(np.linalg.norm(target - center))
    if len(cam) == 0:
        return rot, 1.0, np.zeros(2), (1, 1), np.full(1, np.inf, np.float32)
    xy = cam[:, :2] / cam[:, 2:3]
    lo, hi = xy.min(0), xy.max(0)
    focal = dist / config.bin_size
    pad = 2
    span = (hi - lo) * focal
    if span.max() + 2 * pad > config.max_bins:
        focal *= (config.max_bins - 2 * pad) / max(float(span.max()), 1e-12)
    offset = pad - lo * focal
    w, h = (np.ceil((hi - lo) * focal).astype(np.int64) + 2 * pad + 1).tolist()
    uv = np.floor(xy * focal + offset).astype(np.int64)
    uv[:, 0] = np.clip(uv[:, 0], 0, w - 1)
    uv[:, 1] = np.clip(uv[:, 1], 0, h - 1)
    img = np.full(h * w, np.inf)
    np.minimum.at(img, uv[:, 1] * w + uv[:, 0], cam[:, 2])
    img = img.reshape(h, w)
    if config.neighbourhood > 1:
        img = minimum_filter(img, size=config.neighbourhood, mode="constant", cval=np.inf)
    return rot, focal, offset, (w, h), img.ravel().astype(np.float32)


def build_depth_maps(points: Sequence[np.ndarray], viewpoints: Sequence[np.ndarray],
                     point_views: Optional[Sequence[Optional[np.ndarray]]] = None,
                     config: DepthMapConfig = DepthMapConfig()) -> DepthMaps:
    """The depth maps of T objects (see the module docstring).

    points : per object (K_t, 3) observed points; viewpoints : per object (V_t, 3) sensor positions
    in the same frame (V_t = 0: nothing is known, the object's samples are never tested); point_views : per object None (every point seen from every
    viewpoint: the nearest wins in each bin) or (K_t,) int64 the viewpoint that saw each point.
    """
    if len(points) != len(viewpoints) or (point_views is not None and len(point_views) != len(points)):
        raise ValueError(f"need one viewpoint set (and view labels) per object, got {len(points)} objects, "
                         f"{len(viewpoints)} viewpoint sets")
    t = len(points)
    cams = [as_array(f"viewpoints[{i}]", v, np.float64, (None, 3)) for i, v in enumerate(viewpoints)]
    if t == 0:
        raise ValueError("build_depth_maps needs at least one object")
    v_max = max(1, max(len(c) for c in cams))
    rot = np.tile(np.eye(3), (t, v_max, 1, 1))
    center = np.zeros((t, v_max, 3))
    focal = np.ones((t, v_max))
    offset = np.zeros((t, v_max, 2))
    size = np.ones((t, v_max, 2), np.int64)
    start = np.zeros((t, v_max), np.int64)
    valid = np.zeros((t, v_max), bool)
    chunks, n = [], 0
    for i, (pts, cam) in enumerate(zip(points, cams)):
        pts = as_array(f"points[{i}]", pts, np.float64, (None, 3))
        labels = None if point_views is None or point_views[i] is None else \
            as_array(f"point_views[{i}]", point_views[i], np.int64, (len(pts),))
        for v, c in enumerate(cam):
            sel = pts if labels is None else pts[labels == v]
            if len(sel) == 0:
                continue
            r, f, o, wh, img = _one_map(sel, c, config)
            rot[i, v], center[i, v], focal[i, v], offset[i, v], size[i, v] = r, c, f, o, wh
            start[i, v], valid[i, v] = n, True
            chunks.append(img)
            n += len(img)
    depth = np.concatenate(chunks) if chunks else np.full(1, np.inf, np.float32)
    f32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))  # noqa: E731
    return DepthMaps(f32(rot), f32(center), f32(focal), f32(offset), torch.from_numpy(size),
                     torch.from_numpy(start), torch.from_numpy(depth), torch.from_numpy(valid), float(config.margin))


def free_space_violation(samples: torch.Tensor, maps: DepthMaps, owner: torch.Tensor) -> torch.Tensor:
    """(B, S) how far each shape sample lies in front of the observed surface beyond the margin
    (>= 0, the largest over the views; differentiable in ``samples``).

    samples : (B, S, 3) in the maps' frame; owner : (B,) int64 the object (row of ``maps``) of each shape.
    """
    if samples.ndim != 3 or samples.shape[-1] != 3:
        raise ValueError(f"samples must have shape (B, S, 3), got {tuple(samples.shape)}")
    owner = torch.as_tensor(owner, dtype=torch.int64)
    if owner.shape != (samples.shape[0],):
        raise ValueError(f"owner must have shape ({samples.shape[0]},), got {tuple(owner.shape)}")
    dt = samples.dtype
    rot = maps.rotation[owner].to(dt)  # (B, V, 3, 3)
    rel = samples[:, None] - maps.center[owner].to(dt)[:, :, None]  # (B, V, S, 3)
    cam = torch.einsum("bvij,bvsj->bvsi", rot, rel)
    z = cam[..., 2]
    with torch.no_grad():
        zs = z.clamp_min(1e-9)
        f = maps.focal[owner].to(dt)[..., None]
        off = maps.offset[owner].to(dt)
        u = torch.floor(cam[..., 0] / zs * f + off[..., 0:1]).to(torch.int64)
        v = torch.floor(cam[..., 1] / zs * f + off[..., 1:2]).to(torch.int64)
        wh = maps.size[owner]
        w, h = wh[..., 0:1], wh[..., 1:2]
        inside = (z > 1e-9) & (u >= 0) & (u < w) & (v >= 0) & (v < h) & maps.valid[owner][..., None]
        idx = maps.start[owner][..., None] + v.clamp(min=0) * w + u.clamp(min=0)
        idx = torch.where(inside, idx, torch.zeros_like(idx))
        seen = maps.depth[idx].to(dt)
        seen = torch.where(inside, seen, torch.full_like(seen, float("inf")))
        test = torch.isfinite(seen)
        seen = torch.where(test, seen, torch.zeros_like(seen))
    viol = torch.where(test, torch.relu(seen - maps.margin - z), torch.zeros_like(z))
    return viol.amax(dim=1)


__all__ = ["DepthMapConfig", "DepthMaps", "look_at_rotation", "build_depth_maps", "free_space_violation"]
