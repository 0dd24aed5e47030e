"""Small synthetic box scenes for the front-end tests: a floor, two walls, box objects, tables and
chairs, surface-sampled with Gaussian noise and uniform outliers (fixed seeds).

Attributes of the generated clouds: ``instance`` (object id, -1 for floor/walls/outliers) and
``outlier`` (1 for the injected outliers).
"""
from __future__ import annotations

from typing import List, Tuple

import numpy as np

from scan2cad_jrd.structures import PointCloud

Box = Tuple[np.ndarray, np.ndarray]  # (lo (3,), hi (3,))


def sample_boxes(boxes: List[Box], density: float, rng: np.random.Generator, bottom: bool = False) -> np.ndarray:
    """Points on the surfaces of axis-aligned boxes, ``density`` points per m² (bottom faces optional)."""
    out = []
    for lo, hi in boxes:
        ext = hi - lo
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            area = ext[u] * ext[v]
            for side in (0, 1):
                if axis == 2 and side == 0 and not bottom:
                    continue
                k = rng.poisson(area * density)
                p = lo + rng.random((k, 3)) * ext
                p[:, axis] = hi[axis] if side else lo[axis]
                out.append(p)
    return np.concatenate(out) if out else np.zeros((0, 3))


def table_boxes(x: float, y: float, w: float = 1.2, d: float = 0.8, h: float = 0.75) -> List[Box]:
    top = (np.array([x - w / 2, y - d / 2, h - 0.04]), np.array([x + w / 2, y + d / 2, h]))
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = x + sx * (w / 2 - 0.06), y + sy * (d / 2 - 0.06)
            legs.append((np.array([cx - 0.03, cy - 0.03, 0.0]), np.array([cx + 0.03, cy + 0.03, h - 0.04])))
    return [top] + legs


def chair_boxes(x: float, y: float, facing_plus_y: bool = True) -> List[Box]:
    """A chair whose back is on the -Y side when it faces +Y."""
    s = 0.45
    seat = (np.array([x - s / 2, y - s / 2, 0.42]), np.array([x + s / 2, y + s / 2, 0.47]))
    by = y - s / 2 if facing_plus_y else y + s / 2 - 0.05
    back = (np.array([x - s / 2, by, 0.47]), np.array([x + s / 2, by + 0.05, 0.95]))
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = x + sx * (s / 2 - 0.03), y + sy * (s / 2 - 0.03)
            legs.append((np.array([cx - 0.02, cy - 0.02, 0.0]), np.array([cx + 0.02, cy + 0.02, 0.42])))
    return [seat, back] + legs


def make_room(seed: int, n_objects: int = 5, density: float = 1500.0, noise: float = 0.003,
              outlier_fraction: float = 0.01, walls: bool = True, floor: bool = True,
              touching: bool = False) -> Tuple[PointCloud, List[np.ndarray]]:
    """A 6 x 5 m room (floor at z = 0, walls at x = 0 and y = 0) with separated box objects.

    touching : add a table with a chair pushed under it (the chair back touches the table top).
    Returns ``(cloud in the world frame, per-object boxes)``.
    """
    rng = np.random.default_rng(seed)
    size = np.array([6.0, 5.0])
    parts, labels = [], []
    if floor:
        f = np.c_[rng.random((int(size.prod() * density), 2)) * size, np.zeros(int(size.prod() * density))]
        parts.append(f)
        labels.append(np.full(len(f), -1))
    if walls:
        for axis in (0, 1):
            k = int(size[1 - axis] * 2.5 * density)
            w = np.zeros((k, 3))
            w[:, 1 - axis] = rng.random(k) * size[1 - axis]
            w[:, 2] = rng.random(k) * 2.5
            parts.append(w)
            labels.append(np.full(k, -1))
    placed: List[Tuple[np.ndarray, np.ndarray]] = []  # footprint lo/hi with margin
    objects = []

    def free(lo, hi):
        return all(np.any(hi + 0.3 < plo) or np.any(lo - 0.3 > phi) for plo, phi in placed)

    if touching:
        tx, ty = 3.0, 2.5
        # Pushed in: the seat is under the top and the back's outer face is flush with the edge.
        objs_t = table_boxes(tx, ty)
        chair_y = ty - 0.4 + 0.225  # back outer face at the table edge y = ty - 0.4
        objs_c = chair_boxes(tx, chair_y, facing_plus_y=True)
        for inst, boxes in ((len(objects), objs_t), (len(objects) + 1, objs_c)):
            pts = sample_boxes(boxes, density, rng)
            parts.append(pts)
            labels.append(np.full(len(pts), inst))
            objects.append(boxes)
        placed.append((np.array([tx - 0.9, ty - 0.9]), np.array([tx + 0.9, ty + 0.6])))
    tries = 0
    while len(objects) < n_objects + (2 if touching else 0) and tries < 500:
        tries += 1
        ext = np.array([rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.4)])
        lo_xy = rng.uniform([0.3, 0.3], size - ext[:2] - 0.3)
        if not free(lo_xy, lo_xy + ext[:2]):
            continue
        placed.append((lo_xy, lo_xy + ext[:2]))
        lo = np.r_[lo_xy, 0.0]
        boxes = [(lo, lo + ext)]
        pts = sample_boxes(boxes, density, rng)
        parts.append(pts)
        labels.append(np.full(len(pts), len(objects)))
        objects.append(boxes)
    pts = np.concatenate(parts)
    pts = pts + rng.normal(0.0, noise, pts.shape)
    lab = np.concatenate(labels).astype(np.int64)
    n_out = int(outlier_fraction * len(pts))
    out = rng.uniform([0.0, 0.0, 0.0], [size[0], size[1], 2.5], (n_out, 3))
    pts = np.concatenate([pts, out])
    lab = np.concatenate([lab, np.full(n_out, -1)])
    flag = np.r_[np.zeros(len(pts) - n_out, np.int64), np.ones(n_out, np.int64)]
    return PointCloud(pts, attributes={"instance": lab, "outlier": flag}), objects


def random_rigid(seed: int, max_tilt_deg: float = 30.0) -> np.ndarray:
    """(4, 4) a random rotation (tilt up to ``max_tilt_deg`` plus any yaw) and translation."""
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi)
    tilt = np.radians(rng.uniform(0, max_tilt_deg))
    axis = np.array([np.cos(rng.uniform(0, 2 * np.pi)), np.sin(rng.uniform(0, 2 * np.pi)), 0.0])
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r_tilt = np.eye(3) + np.sin(tilt) * k + (1 - np.cos(tilt)) * k @ k
    c, s = np.cos(yaw), np.sin(yaw)
    r_yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    m = np.eye(4)
    m[:3, :3] = r_tilt @ r_yaw
    m[:3, 3] = rng.uniform(-3, 3, 3)
    return m


def camera_from_world(height: float = 1.5, pitch_deg: float = 30.0) -> np.ndarray:
    """(4, 4) world (Z up) -> a camera frame (x right, y down, z forward) at ``height`` above the
    origin, looking along world +Y pitched down by ``pitch_deg``."""
    # Camera axes expressed in world coordinates.
    p = np.radians(pitch_deg)
    fwd = np.array([0.0, np.cos(p), -np.sin(p)])
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(fwd, right)
    r = np.stack([right, down, fwd])  # rows: camera axes -> camera_from_world rotation
    eye = np.array([0.0, 0.0, height])
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = -r @ eye
    return m


def instance_iou(pred: List[np.ndarray], truth: np.ndarray) -> np.ndarray:
    """(G, P) IoU between ground-truth instances (labels ``truth`` (N,), >= 0) and predicted index sets."""
    ids = np.unique(truth[truth >= 0])
    iou = np.zeros((len(ids), len(pred)))
    for j, p in enumerate(pred):
        lab = truth[p]
        for i, g in enumerate(ids):
            inter = np.sum(lab == g)
            union = np.sum(truth == g) + len(p) - inter
            iou[i, j] = inter / union if union else 0.0
    return iou


def view_from_camera(cloud: PointCloud, camera_from_world_m: np.ndarray, near: float = 0.4,
                     half_fov: Tuple[float, float] = (0.6, 0.45)) -> PointCloud:
    """``cloud`` in the camera frame, cropped to the points inside the camera's frustum."""
    c = cloud.transformed(camera_from_world_m)
    p = c.points
    z = np.maximum(p[:, 2], 1e-9)
    keep = (p[:, 2] > near) & (np.abs(p[:, 0] / z) < half_fov[0]) & (np.abs(p[:, 1] / z) < half_fov[1])
    return c.select(keep)


def make_tabletop(seed: int, density: float = 6000.0, noise: float = 0.002) -> PointCloud:
    """A table top (1.2 x 0.8 m at 0.75 m, legs, no floor) with three boxes on it, world frame."""
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    table = table_boxes(0.0, 1.2)
    pts = sample_boxes(table, density, rng)
    parts.append(pts)
    labels.append(np.full(len(pts), -1))
    for i, (x, y, s, h) in enumerate([(-0.35, 1.1, 0.12, 0.2), (0.0, 1.3, 0.2, 0.1), (0.35, 1.05, 0.08, 0.25)]):
        lo = np.array([x - s / 2, y - s / 2, 0.75])
        pts = sample_boxes([(lo, lo + [s, s, h])], density, rng)
        parts.append(pts)
        labels.append(np.full(len(pts), i))
    pts = np.concatenate(parts)
    pts += rng.normal(0, noise, pts.shape)
    return PointCloud(pts, attributes={"instance": np.concatenate(labels).astype(np.int64)})

