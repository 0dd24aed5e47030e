"""Pinhole cameras for the virtual scanner and the photo renderer.

Camera frame: x right, y down, z forward (a depth sensor's / OpenCV's frame). Poses are
``world_from_camera`` (4, 4) rigid transforms, so a camera-frame point ``p_c`` is at
``R @ p_c + t`` in the world.

Pixel convention (the one COLMAP uses): the top-left corner of the image is ``(0, 0)`` and pixel
``(i, j)`` (column ``i``, row ``j``) covers ``[i, i + 1) x [j, j + 1)``; its centre is
``(i + 0.5, j + 0.5)``. Rays are cast through pixel centres, so a point that projects to
``(x, y)`` was seen by pixel ``(floor(x), floor(y))``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Union

import numpy as np

from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.structures._checks import as_array

Generator = np.random.Generator
SeedLike = Union[int, np.random.Generator]


def as_generator(seed: SeedLike) -> np.random.Generator:
    """A ``numpy.random.Generator`` from an int seed (or the generator itself)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(int(seed))


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole intrinsics in pixels (no distortion).

    fx, fy : focal lengths; cx, cy : principal point (COLMAP convention, see module doc);
    width, height : image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float) -> "PinholeIntrinsics":
        """Square pixels, principal point at the image centre, horizontal field of view ``fov_x_deg``."""
        if not 0.0 < fov_x_deg < 180.0:
            raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {fov_x_deg}")
        f = (width / 2.0) / math.tan(math.radians(fov_x_deg) / 2.0)
        return cls(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=int(width), height=int(height))

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_x_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx)))

    @property
    def fov_y_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy)))

    def scaled(self, factor: int) -> "PinholeIntrinsics":
        """Intrinsics of the same camera at ``factor`` times the resolution (for supersampling)."""
        k = int(factor)
        if k < 1:
            raise ValueError(f"scale factor must be >= 1, got {factor}")
        return PinholeIntrinsics(self.fx * k, self.fy * k, self.cx * k, self.cy * k, self.width * k, self.height * k)

    def to_json(self) -> dict:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "K": self.matrix.tolist(),
        }


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) float64 ``world_from_camera`` of a camera at ``eye`` looking at ``target``.

    The camera's z axis points at the target, its x axis is horizontal (perpendicular to ``up``) and
    its y axis points "down" (against ``up``). When the view direction is parallel to ``up`` the
    world y axis is used as a fallback up vector.
    """
    eye = as_array("eye", eye, np.float64, (3,))
    target = as_array("target", target, np.float64, (3,))
    up = as_array("up", up, np.float64, (3,))
    forward = target - eye
    n = np.linalg.norm(forward)
    if n < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z = forward / n
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9 * max(np.linalg.norm(up), 1.0):
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def camera_from_world(world_from_camera: np.ndarray) -> np.ndarray:
    """(4, 4) inverse of a rigid ``world_from_camera``."""
    m = as_array("world_from_camera", world_from_camera, np.float64, (4, 4))
    inv = np.eye(4)
    inv[:3, :3] = m[:3, :3].T
    inv[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return inv


def pixel_directions(intrinsics: PinholeIntrinsics) -> np.ndarray:
    """(H*W, 3) float64 camera-frame ray directions through the pixel centres, row-major.

    The z component is 1, so a distance along the ray equals the depth (camera z).
    """
    u = (np.arange(intrinsics.width) + 0.5 - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) + 0.5 - intrinsics.cy) / intrinsics.fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)


def camera_rays(intrinsics: PinholeIntrinsics, world_from_camera: np.ndarray) -> np.ndarray:
    """(H*W, 6) float32 world-frame rays ``[origin, direction]`` through the pixel centres, row-major.

    Directions are not normalised: their camera-frame z component is 1, so Open3D's ``t_hit`` is the
    depth of the hit.
    """
    m = as_array("world_from_camera", world_from_camera, np.float64, (4, 4))
    d = pixel_directions(intrinsics) @ m[:3, :3].T
    rays = np.empty((len(d), 6), np.float32)
    rays[:, :3] = m[:3, 3]
    rays[:, 3:] = d
    return rays


def project(points: np.ndarray, intrinsics: PinholeIntrinsics, world_from_camera: np.ndarray):
    """Project world points into a camera.

    points : (N, 3) world coordinates. Returns ``(xy (N, 2) float64 continuous pixel coordinates,
    depth (N,) float64 camera z)``; points behind the camera have depth <= 0 (their xy is meaningless).
    """
    pts = as_array("points", points, np.float64, (None, 3))
    c = camera_from_world(world_from_camera)
    pc = apply_transform(c, pts)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = intrinsics.fx * pc[:, 0] / z + intrinsics.cx
        y = intrinsics.fy * pc[:, 1] / z + intrinsics.cy
    return np.stack([x, y], axis=1), z


def scan_trajectory(
    target_box: np.ndarray,
    n_views: int,
    arc_deg: float = 60.0,
    height: float = 1.5,
    distance: float = 2.0,
    seed: SeedLike = 0,
    azimuth_deg: Optional[float] = None,
    jitter_m: float = 0.03,
    target_jitter_m: float = 0.05,
    target_height: Optional[float] = None,
) -> List[np.ndarray]:
    """Camera poses of a person walking an arc around a target while scanning it.

    target_box : (2, 3) float64 ``[min corner, max corner]`` of the object or room.
    n_views : number of poses (>= 1), spread evenly along an arc of ``arc_deg`` degrees (one view sits
        in the middle of the arc).
    height : camera height (world z) in metres; distance : horizontal distance from the box centre.
    azimuth_deg : direction of the arc's middle seen from the box centre, measured from +X towards +Y
        (``-90`` = in front of an object facing -Y); random when None.
    jitter_m, target_jitter_m : std of the Gaussian jitter of each eye position and look-at point.
    target_height : height of the look-at point (default: the box centre's z).

    Returns a list of ``n_views`` (4, 4) float64 ``world_from_camera`` poses.
    """
    box = as_array("target_box", target_box, np.float64, (2, 3))
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    if distance <= 0:
        raise ValueError(f"distance must be positive, got {distance}")
    rng = as_generator(seed)
    centre = box.mean(axis=0)
    if target_height is not None:
        centre = np.array([centre[0], centre[1], float(target_height)])
    mid = math.radians(rng.uniform(0.0, 360.0) if azimuth_deg is None else azimuth_deg)
    half = math.radians(arc_deg) / 2.0
    offsets = np.zeros(1) if n_views == 1 else np.linspace(-half, half, n_views)
    az = mid + offsets
    eyes = np.stack([centre[0] + distance * np.cos(az), centre[1] + distance * np.sin(az), np.full(n_views, height)], 1)
    eyes = eyes + rng.normal(0.0, jitter_m, size=eyes.shape)
    targets = centre + rng.normal(0.0, target_jitter_m, size=(n_views, 3))
    return [look_at(e, t) for e, t in zip(eyes, targets)]


__all__ = [
    "PinholeIntrinsics", "look_at", "camera_from_world", "pixel_directions", "camera_rays", "project",
    "scan_trajectory", "as_generator",
]
