"""The renderer casts rays only where the geometry may be (its footprint): the images equal casting
every ray, pixel for pixel, and the footprint holds every pixel any ray of which hits."""
from __future__ import annotations

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.synth.furniture import primitives as pr
from scan2cad_jrd.testing.render_reference import render_views_every_ray
from scan2cad_jrd.viz.overlay import point_spheres
from scan2cad_jrd.viz.render import Camera, RenderConfig, camera_for_box, camera_rays, camera_rays_at, footprint, render_views


def _scene():
    rng = np.random.default_rng(3)
    box = pr.box((0.0, 0.0, 0.0), (0.3, 0.2, 0.4))
    leg = pr.box((0.5, 0.1, -0.2), (0.01, 0.01, 0.3))  # thin: a few pixels wide
    sv, sf = point_spheres(rng.uniform(-0.5, 0.5, (300, 3)), 0.01)
    return [(box.vertices, box.faces, (0.8, 0.3, 0.2)), (leg.vertices, leg.faces, (0.2, 0.3, 0.8)),
            (sv, sf, (0.1, 0.6, 0.2))]


def _cameras():
    lo, hi = (-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)
    return [camera_for_box(lo, hi),
            camera_for_box(lo, hi, direction=(-0.7, 1.0, 0.4)),
            Camera(eye=(0.2, -1.2, 0.1), target=(0.6, 0.0, 0.0), fov_deg=40.0),  # geometry cut by the image border
            Camera(eye=(0.0, 0.0, 0.0), target=(0.0, 1.0, 0.2), fov_deg=60.0)]  # eye inside: vertices behind it


def test_render_views_equal_casting_every_ray():
    meshes = _scene()
    back = np.random.default_rng(0).integers(0, 256, (30, 41, 3)).astype(np.uint8)
    for ss in (1, 2, 3):
        rc = RenderConfig(supersample=ss, n_threads=1)
        for background in (None, back):
            got = render_views(meshes, 41, 30, _cameras(), rc, background)
            want = render_views_every_ray(meshes, 41, 30, _cameras(), rc, background)
            for g, w in zip(got, want):
                assert g.shape == (30, 41, 3) and g.dtype == np.uint8
                np.testing.assert_array_equal(g, w)
    assert not np.array_equal(got[0], got[1])  # the cameras see different pictures


def test_footprint_holds_every_hit_pixel_and_little_else():
    o3d = open3d()
    meshes = _scene()[:2]
    offs = np.cumsum([0] + [len(v) for v, _, _ in meshes[:-1]])
    verts = np.concatenate([v for v, _, _ in meshes]).astype(np.float32)
    tris = np.concatenate([f + o for (_, f, _), o in zip(meshes, offs)]).astype(np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    for cam in _cameras()[:3]:
        for ss in (1, 2):
            mask = footprint(verts, tris, cam, 64, 48, ss)
            hits = np.isfinite(scene.cast_rays(o3d.core.Tensor(camera_rays(cam, 64 * ss, 48 * ss)))["t_hit"].numpy())
            hit_px = hits.reshape(48, ss, 64, ss).any(axis=(1, 3))
            assert hit_px.any() and not (hit_px & ~mask).any()
            assert mask.sum() < 0.6 * mask.size  # rays are saved: the box and leg fill well under half the view
    assert footprint(verts, tris, _cameras()[3], 64, 48, 2).all()  # eye among the vertices: every pixel
    assert not footprint(verts, tris[:0], _cameras()[0], 64, 48).any()


def test_camera_rays_at_are_camera_rays_bit_for_bit():
    cam = Camera(eye=(1.0, -2.5, 1.4), target=(0.1, 0.2, 0.3), fov_deg=35.0)
    full = camera_rays(cam, 37, 23)
    rows, cols = np.nonzero(np.random.default_rng(1).random((23, 37)) < 0.4)
    np.testing.assert_array_equal(camera_rays_at(cam, 37, 23, rows, cols), full[rows, cols])
