"""A small CPU renderer: Open3D ray casting + Lambert shading, for previews and reports.

``render_mesh_parts`` takes any list of ``(vertices, faces, rgb)`` meshes and a :class:`Camera`,
casts one ray per pixel (optionally several, then box-filters them down) with
``open3d.t.geometry.RaycastingScene`` and shades each hit with a key light from above-left of the
camera, a weak fill light and ambient light, on a white background. ``render_views`` renders one
scene from several cameras with one ray-casting scene (one BVH build). Rays are cast only for
the pixels the geometry may cover (:func:`footprint`, a conservative bound from the projected
triangles); every other pixel is the background, so the image is the same as casting every ray.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd.deps import open3d

LOG = logging.getLogger(__name__)

Vec3 = Tuple[float, float, float]

#: Default viewing direction (from the target towards the eye): front (-Y), right (+X), above.
FRONT_RIGHT_ABOVE: Vec3 = (0.75, -1.0, 0.6)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target``; ``fov_deg`` spans the image width."""

    eye: Vec3
    target: Vec3
    up: Vec3 = (0.0, 0.0, 1.0)
    fov_deg: float = 30.0


@dataclass(frozen=True)
class RenderConfig:
    """Shading and sampling settings.

    background : RGB 0..255; ambient : light reaching every lit surface (0..1);
    key_light : direction towards the key light in camera coordinates (x right, y up, z back
    towards the viewer); fill : strength of a light from the camera itself; supersample : rays per
    pixel side (2 = 4 rays per pixel, box-filtered); n_threads : ray-casting threads (0 = all).
    """

    background: Vec3 = (255, 255, 255)
    ambient: float = 0.28
    key_light: Vec3 = (-0.5, 0.8, 0.6)
    fill: float = 0.25
    supersample: int = 2
    n_threads: int = 0


def camera_for_box(
    lo, hi, direction: Vec3 = FRONT_RIGHT_ABOVE, fov_deg: float = 30.0, margin: float = 1.08, aspect: float = 1.0
) -> Camera:
    """A camera looking at the centre of the box ``lo``..``hi`` (3,) from ``direction`` (from the
    box towards the eye), far enough away that the box's bounding sphere fits the image
    (``aspect`` = width / height) with ``margin``."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
        raise ValueError(f"camera_for_box needs lo <= hi, two (3,) arrays, got {lo} and {hi}")
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    half_w = np.radians(fov_deg) / 2
    half_h = np.arctan(np.tan(half_w) / aspect)
    dist = margin * radius / np.sin(min(half_w, half_h))
    eye = centre + dist * d
    return Camera(tuple(eye.tolist()), tuple(centre.tolist()), (0.0, 0.0, 1.0), float(fov_deg))


def _check_mesh(i: int, item) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        v, f, c = item
    except (TypeError, ValueError) as exc:
        raise ValueError(f"mesh {i} must be a (vertices, faces, rgb) triple") from exc
    v = np.asarray(v, np.float32)
    f = np.asarray(f)
    c = np.asarray(c, np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"mesh {i} vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"mesh {i} faces must have shape (F, 3), got {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"mesh {i} faces index outside its {len(v)} vertices")
    if c.shape != (3,) or np.any(c < 0) or np.any(c > 1):
        raise ValueError(f"mesh {i} rgb must be 3 floats in [0, 1], got {c}")
    return v, f.astype(np.uint32), c


def render_mesh_parts(
    meshes: Sequence[Tuple[np.ndarray, np.ndarray, Sequence[float]]],
    width: int,
    height: int,
    camera: Camera,
    config: RenderConfig = RenderConfig(),
    background_image: Optional[np.ndarray] = None,
) -> np.ndarray:
    """Render ``meshes`` and return the image, (height, width, 3) uint8.

    meshes : ``(vertices (V, 3) float, faces (F, 3) int, rgb (3,) floats in [0, 1])`` per mesh;
    faces may wind either way (shading is two-sided). background_image : (height, width, 3) uint8
    shown where no mesh is hit instead of ``config.background``.
    """
    return render_views(meshes, width, height, [camera], config, background_image)[0]


def render_views(
    meshes: Sequence[Tuple[np.ndarray, np.ndarray, Sequence[float]]],
    width: int,
    height: int,
    cameras: Sequence[Camera],
    config: RenderConfig = RenderConfig(),
    background_image: Optional[np.ndarray] = None,
) -> List[np.ndarray]:
    """:func:`render_mesh_parts` of the same ``meshes`` from each of ``cameras``: one
    (height, width, 3) uint8 image per camera, the ray-casting scene (its BVH: most of the cost of
    a large scene, e.g. thousands of point spheres) built once for all of them;
    ``background_image`` (height, width, 3) uint8 behind every view (None: ``config.background``)."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width} x {height}")
    o3d = open3d()
    checked = [_check_mesh(i, m) for i, m in enumerate(meshes)]
    ss = max(1, int(config.supersample))
    w, h = width * ss, height * ss
    if background_image is not None:
        background_image = np.asarray(background_image)
        if background_image.shape != (height, width, 3) or background_image.dtype != np.uint8:
            raise ValueError(f"background_image must be ({height}, {width}, 3) uint8, got "
                             f"{background_image.shape} {background_image.dtype}")
    checked = [m for m in checked if len(m[1])]
    scene = None
    if checked:
        # One merged geometry: one BVH, and the triangle id tells the mesh (its colour).
        offs = np.cumsum([0] + [len(v) for v, _, _ in checked[:-1]])
        verts = np.concatenate([v for v, _, _ in checked])
        tris = np.concatenate([f + np.uint32(o) for (_, f, _), o in zip(checked, offs)])
        face_mesh = np.repeat(np.arange(len(checked)), [len(f) for _, f, _ in checked])
        colours = np.stack([c for _, _, c in checked])
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        LOG.debug("rendering %d triangles of %d meshes with %d x %d rays from %d camera(s)", len(tris), len(checked),
                  w, h, len(cameras))
    base = _background_pixels(config, background_image, height, width, ss)
    back_sub = None if background_image is None else background_image.astype(np.float64) / 255.0
    images = []
    for camera in cameras:
        if scene is None:
            images.append(base.copy())
            continue
        rows, cols = np.nonzero(footprint(verts, tris, camera, width, height, ss))
        # every ray of a pixel the geometry may cover, its ss x ss sub-pixels in row-major order
        sub_r = (rows[:, None] * ss + np.arange(ss)[None, :])[:, :, None]
        sub_c = (cols[:, None] * ss + np.arange(ss)[None, :])[:, None, :]
        sub_r, sub_c = np.broadcast_arrays(sub_r, sub_c)
        rays = camera_rays_at(camera, w, h, sub_r.ravel(), sub_c.ravel())
        n_sub = ss * ss
        if back_sub is None:
            vals = np.empty((len(rays), 3), np.float64)
            vals[:] = np.asarray(config.background, np.float64) / 255.0
        else:
            vals = np.repeat(back_sub[rows, cols], n_sub, axis=0)
        if len(rays):
            eye = np.asarray(camera.eye, np.float64)
            target = np.asarray(camera.target, np.float64)
            ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=int(config.n_threads))
            hit = np.isfinite(ans["t_hit"].numpy())
            if hit.any():
                dirs = rays[:, 3:][hit].astype(np.float64)
                dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
                nrm = ans["primitive_normals"].numpy()[hit].astype(np.float64)
                facing = np.einsum("ij,ij->i", nrm, dirs)
                nrm *= -np.sign(facing)[:, None]  # face the viewer
                key = _camera_to_world(eye, target, np.asarray(camera.up, np.float64),
                                       np.asarray(config.key_light, np.float64))
                lam = np.clip(nrm @ key, 0.0, None)
                # -(flipped normal · dir), i.e. |normal · dir| exactly: the flip only negates terms
                fill = np.abs(facing)
                shade = config.ambient + (1.0 - config.ambient - config.fill) * lam + config.fill * fill
                prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
                vals[hit] = np.clip(colours[face_mesh[prim]] * shade[:, None], 0.0, 1.0)
        # the box filter of :func:`box_downsample`, same summation order, on the covered pixels only
        vals = vals.reshape(len(rows), n_sub, 3)
        acc = np.zeros((len(rows), 3), np.float64)
        for k in range(n_sub):
            acc += vals[:, k]
        img = base.copy()
        img[rows, cols] = np.round((acc / n_sub if ss > 1 else acc) * 255.0).astype(np.uint8)
        images.append(img)
    return images


def _background_pixels(config: RenderConfig, background_image: Optional[np.ndarray], height: int, width: int,
                       ss: int) -> np.ndarray:
    """(height, width, 3) uint8: the image where no ray hits (the background, box-filtered as a
    render of nothing would be)."""
    if background_image is None:
        block = np.broadcast_to(np.asarray(config.background, np.float64) / 255.0, (ss, ss, 3))
        one = box_downsample(block, ss) if ss > 1 else block
        return np.broadcast_to(np.round(one * 255.0).astype(np.uint8), (height, width, 3)).copy()
    back = np.repeat(np.repeat(background_image.astype(np.float64) / 255.0, ss, axis=0), ss, axis=1)
    return np.round((box_downsample(back, ss) if ss > 1 else back) * 255.0).astype(np.uint8)


def footprint(vertices: np.ndarray, triangles: np.ndarray, camera: Camera, width: int, height: int,
              supersample: int = 1) -> np.ndarray:
    """(height, width) bool: the pixels whose rays (``supersample`` x ``supersample`` per pixel, as
    :func:`render_views` casts them) may hit one of ``triangles`` (T, 3) int of ``vertices`` (V, 3)
    float; every other pixel's rays certainly miss them.

    Conservative: each triangle marks the bounding rectangle of its projected vertices, grown by
    one sub-pixel on each side (a triangle in front of the eye projects inside its vertices'
    convex hull). When a vertex is not in front of the eye every pixel is marked.
    """
    ss = max(1, int(supersample))
    w, h = width * ss, height * ss
    mask = np.zeros((height, width), bool)
    tris = np.asarray(triangles, np.int64).reshape(-1, 3)
    if len(tris) == 0:
        return mask
    eye, fwd, right, up, tx, ty = _camera_basis(camera, w, h)
    d = np.asarray(vertices, np.float64) - eye
    z = d @ fwd
    if not (np.all(np.isfinite(d)) and np.all(z > 1e-9 * max(1.0, float(np.abs(d).max())))):
        mask[:] = True
        return mask
    col = ((d @ right) / z / tx + 1.0) / 2.0 * w - 0.5
    row = (1.0 - (d @ up) / z / ty) / 2.0 * h - 0.5
    tc, tr = col[tris], row[tris]
    c0 = np.floor(tc.min(1)) - 1
    c1 = np.ceil(tc.max(1)) + 1
    r0 = np.floor(tr.min(1)) - 1
    r1 = np.ceil(tr.max(1)) + 1
    keep = (c1 >= 0) & (c0 <= w - 1) & (r1 >= 0) & (r0 <= h - 1)
    if not keep.any():
        return mask
    # sub-pixel rectangles -> pixel rectangles, marked with a 2-D difference array
    c0, c1 = (np.clip(a[keep], 0, w - 1).astype(np.int64) // ss for a in (c0, c1))
    r0, r1 = (np.clip(a[keep], 0, h - 1).astype(np.int64) // ss for a in (r0, r1))
    n = (height + 1) * (width + 1)
    stride = width + 1
    diff = (np.bincount(r0 * stride + c0, minlength=n) - np.bincount(r0 * stride + c1 + 1, minlength=n)
            - np.bincount((r1 + 1) * stride + c0, minlength=n) + np.bincount((r1 + 1) * stride + c1 + 1, minlength=n))
    cover = diff.reshape(height + 1, width + 1).cumsum(0).cumsum(1)
    return cover[:height, :width] > 0


def box_downsample(img: np.ndarray, ss: int) -> np.ndarray:
    """(H * ss, W * ss, C) -> (H, W, C) float64: the mean of each ss x ss block, summed over the
    ss² strided views (several times faster than a mean over the reshaped block axes)."""
    acc = np.zeros((img.shape[0] // ss, img.shape[1] // ss, img.shape[2]), np.float64)
    for i in range(ss):
        for j in range(ss):
            acc += img[i::ss, j::ss]
    return acc / (ss * ss)


def _camera_basis(camera: Camera, width: int, height: int):
    """``(eye, fwd, right, up, tx, ty)``: the camera's position, orthonormal axes (float64) and the
    tangents of its half fields of view across the width and the height."""
    eye = np.asarray(camera.eye, np.float64)
    fwd = np.asarray(camera.target, np.float64) - eye
    norm = np.linalg.norm(fwd)
    if norm == 0:
        raise ValueError(f"camera eye and target coincide at {camera.eye}")
    fwd /= norm
    right = np.cross(fwd, np.asarray(camera.up, np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"camera up {camera.up} is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    tx = np.tan(np.radians(camera.fov_deg) / 2)
    ty = tx * height / width
    return eye, fwd, right, up, tx, ty


def camera_rays(camera: Camera, width: int, height: int) -> np.ndarray:
    """(height, width, 6) float32 rays ``[origin, unit direction]`` through the pixel centres.

    Row 0 is the top of the image, column 0 its left; ``fov_deg`` spans the width. Built here
    rather than with ``RaycastingScene.create_rays_pinhole`` so that the image orientation is
    explicit (that helper's images come out rotated by 180 degrees for this camera convention).
    """
    eye, fwd, right, up, tx, ty = _camera_basis(camera, width, height)
    u = ((np.arange(width) + 0.5) / width * 2 - 1)[None, :] * tx
    v = (1 - (np.arange(height) + 0.5) / height * 2)[:, None] * ty
    # fwd, right, up are orthonormal: |fwd + u right + v up| = sqrt(1 + u² + v²), so each direction
    # component is one (height, width) expression (no (height, width, 3) float64 temporaries)
    inv = 1.0 / np.sqrt(1.0 + u * u + v * v)
    rays = np.empty((height, width, 6), np.float32)
    rays[..., :3] = eye
    for k in range(3):
        rays[..., 3 + k] = (fwd[k] + u * right[k] + v * up[k]) * inv
    return rays


def camera_rays_at(camera: Camera, width: int, height: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(N, 6) float32: the rays of :func:`camera_rays` (bit for bit) at pixels ``rows``, ``cols``
    (N,) int of a (height, width) image, without building the others."""
    eye, fwd, right, up, tx, ty = _camera_basis(camera, width, height)
    rows = np.asarray(rows, np.int64)
    cols = np.asarray(cols, np.int64)
    u = ((np.arange(width) + 0.5) / width * 2 - 1) * tx
    v = (1 - (np.arange(height) + 0.5) / height * 2) * ty
    # camera_rays' expressions, (1 + u²) + v² and (fwd + u right) + v up, with the per-column and
    # per-row terms computed once and gathered: the same float operations in the same order
    inv = 1.0 / np.sqrt((1.0 + u * u)[cols] + (v * v)[rows])
    rays = np.empty((len(rows), 6), np.float32)
    rays[:, :3] = eye
    for k in range(3):
        rays[:, 3 + k] = ((fwd[k] + u * right[k])[cols] + (v * up[k])[rows]) * inv
    return rays


def _camera_to_world(eye: np.ndarray, target: np.ndarray, up: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Map a camera-frame direction (x right, y up, z towards the viewer) to a world unit vector."""
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    w = v[0] * right + v[1] * true_up + v[2] * back
    return w / np.linalg.norm(w)
