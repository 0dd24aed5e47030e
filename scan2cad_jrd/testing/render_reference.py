"""The plain form of :func:`scan2cad_jrd.viz.render.render_views`: every ray of the image cast, the
whole super-sampled image shaded and box-filtered. Tests check the fast renderer (rays only where
the geometry may be) against it, pixel for pixel."""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.viz.render import Camera, RenderConfig, _camera_to_world, box_downsample, camera_rays


def render_views_every_ray(meshes: Sequence[Tuple[np.ndarray, np.ndarray, Sequence[float]]], width: int, height: int,
                           cameras: Sequence[Camera], config: RenderConfig = RenderConfig(),
                           background_image: Optional[np.ndarray] = None) -> List[np.ndarray]:
    """One (height, width, 3) uint8 image per camera, as ``render_views`` (same arguments)."""
    o3d = open3d()
    ss = max(1, int(config.supersample))
    w, h = width * ss, height * ss
    if background_image is not None:
        background = np.repeat(np.repeat(np.asarray(background_image).astype(np.float64) / 255.0, ss, axis=0),
                               ss, axis=1)
    else:
        background = np.broadcast_to(np.asarray(config.background, np.float64) / 255.0, (h, w, 3))
    meshes = [(np.asarray(v, np.float32), np.asarray(f, np.uint32), np.asarray(c, np.float64))
              for v, f, c in meshes if len(f)]
    scene = None
    if meshes:
        offs = np.cumsum([0] + [len(v) for v, _, _ in meshes[:-1]])
        verts = np.concatenate([v for v, _, _ in meshes])
        tris = np.concatenate([f + np.uint32(o) for (_, f, _), o in zip(meshes, offs)])
        face_mesh = np.repeat(np.arange(len(meshes)), [len(f) for _, f, _ in meshes])
        colours = np.stack([c for _, _, c in meshes])
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    images = []
    for camera in cameras:
        img = background.copy()
        if scene is not None:
            eye, target = np.asarray(camera.eye, np.float64), np.asarray(camera.target, np.float64)
            rays = camera_rays(camera, w, h)
            ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=int(config.n_threads))
            hit = np.isfinite(ans["t_hit"].numpy())
            if hit.any():
                dirs = rays[..., 3:][hit].astype(np.float64)
                dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
                nrm = ans["primitive_normals"].numpy()[hit].astype(np.float64)
                nrm *= -np.sign(np.einsum("ij,ij->i", nrm, dirs))[:, None]
                key = _camera_to_world(eye, target, np.asarray(camera.up, np.float64),
                                       np.asarray(config.key_light, np.float64))
                lam = np.clip(nrm @ key, 0.0, None)
                fill = np.clip(-np.einsum("ij,ij->i", nrm, dirs), 0.0, None)
                shade = config.ambient + (1.0 - config.ambient - config.fill) * lam + config.fill * fill
                prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
                img[hit] = np.clip(colours[face_mesh[prim]] * shade[:, None], 0.0, 1.0)
        if ss > 1:
            img = box_downsample(img, ss)
        images.append(np.round(img * 255.0).astype(np.uint8))
    return images


__all__ = ["render_views_every_ray"]
