"""Benchmark: virtual scanner throughput (single objects and rooms) and textured photo renders;
prints the numbers and writes them to benchmarks/results/scanner.md (atomically). Also renders
docs/images/scene_scan.png, a room scan coloured by instance.

    .venv/bin/python benchmarks/bench_scanner.py [--repeats 20] [--quick] [--no-image]

Times are wall-clock medians over ``--repeats`` runs after one warm-up, on whatever CPUs the machine
gives Open3D (its ray casting is multi-threaded; the numpy noise model is single-threaded).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from scan2cad_jrd.io.atomic import write_bytes_atomic, write_text_atomic
from scan2cad_jrd.synth.furniture import random_shape
from scan2cad_jrd.synth.noise import NoiseConfig
from scan2cad_jrd.synth.scanner import ScannerConfig
from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene, room_cameras, scan_object, scan_scene
from scan2cad_jrd.synth.textures import encode_image, render_photos
from scan2cad_jrd.synth.cameras import PinholeIntrinsics

from provenance import header

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "scanner.md"
IMAGE = ROOT / "docs" / "images" / "scene_scan.png"


def _median_time(fn, repeats: int) -> float:
    fn(0)
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        fn(i + 1)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _bench(repeats: int) -> list:
    rows = []
    sources = [random_shape(c, 7) for c in ("chair", "table", "cabinet")]
    for w, h in ((160, 120), (640, 480)):
        for noise_name, noise in (("sensor noise", NoiseConfig()), ("clean", NoiseConfig.clean())):
            cfg = ScannerConfig(width=w, height=h, noise=noise)
            npts = []

            def one(i, cfg=cfg, npts=npts):
                npts.append(len(scan_object(sources[i % 3], 1, cfg, seed=i)))

            t = _median_time(one, repeats)
            rows.append(("single object (chair/table/cabinet), 1 view, floor", f"{w}x{h}", noise_name,
                         1.0 / t, t * 1e3, int(np.median(npts))))
    scene = compose_scene(SceneConfig(n_walls_range=(2, 2), n_objects_range=(5, 5), gt_samples=1000), 3)
    for views in (1, 4):
        cfg = ScannerConfig()
        npts = []

        def room(i, views=views, npts=npts):
            npts.append(len(scan_scene(scene, views, cfg, seed=i).scan))

        t = _median_time(room, max(3, repeats // 4))
        rows.append((f"room, {len(scene.objects)} objects + {len(scene.clutter)} clutter, 2 walls, {views} view(s)",
                     "640x480", "sensor noise", 1.0 / t, t * 1e3, int(np.median(npts))))
    intr = PinholeIntrinsics.from_fov(640, 480, 60.0)
    cams = room_cameras(scene, 8, seed=0, arc_deg=90.0)
    t = _median_time(lambda i: render_photos(scene, [cams[i % 8]], intr, seed=i), max(3, repeats // 4))
    rows.append(("textured photo of the room (render_photos)", "640x480", "texture + image noise",
                 1.0 / t, t * 1e3, 640 * 480))
    return rows


# ------------------------------------------------------------------------------------------ preview


def _octahedra(points: np.ndarray, radius: float):
    """Tiny octahedra around points: (6P, 3) vertices, (8P, 3) faces (a point splat that the
    mesh renderer can shade)."""
    offs = radius * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    tris = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    v = (points[:, None, :] + offs[None]).reshape(-1, 3)
    f = (tris[None] + 6 * np.arange(len(points))[:, None, None]).reshape(-1, 3)
    return v, f


def render_scene_preview(path: Path, width: int = 1200, height: int = 800, voxel: float = 0.02) -> str:
    """Scan a room and render its points coloured by instance (floor light grey, walls dark grey,
    outliers black, the scanning cameras as black diamonds), seen from above the open sides of the
    room; returns a one-line description. Points are voxel-thinned (Open3D) to an even density."""
    import open3d as o3d

    from scan2cad_jrd.viz.contact_sheet import part_colours
    from scan2cad_jrd.viz.render import Camera, RenderConfig, render_mesh_parts

    scene = compose_scene(SceneConfig(n_walls_range=(2, 2), n_objects_range=(6, 6), gt_samples=1000), 21)
    result = scan_scene(scene, 4, ScannerConfig(), seed=5)
    scan = result.scan
    # label per point: instance, or -2 wall, -1 floor, -3 outlier; thinned per label so colours stay pure
    label = np.where(scan.outlier, -3, np.where((scan.instance < 0) & (scan.points[:, 2] > 0.03), -2, scan.instance))
    n_inst = len(scene.objects) + len(scene.clutter)
    cols = part_colours(max(n_inst, 1))
    style = {-1: ((0.8, 0.8, 0.8), 0.6), -2: ((0.55, 0.55, 0.58), 0.6), -3: ((0.0, 0.0, 0.0), 0.4)}
    meshes, drawn = [], 0
    for lab in np.unique(label[label != -3]):
        pts = scan.points[label == lab]
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        thin = np.asarray(pc.voxel_down_sample(voxel).points)
        colour, size = style.get(int(lab), (tuple(cols[int(lab)]), 0.75))
        v, f = _octahedra(thin, size * voxel)
        meshes.append((v, f, colour))
        drawn += len(thin)
    # outliers are thinned by the same overall ratio as the surface points, so their share looks right
    out = scan.points[label == -3]
    rng = np.random.default_rng(0)
    out = out[rng.random(len(out)) < drawn / max(int((label != -3).sum()), 1)]
    v, f = _octahedra(out, style[-3][1] * voxel)
    meshes.append((v, f, style[-3][0]))
    drawn += len(out)
    surf = scan.points[label != -3]
    lo, hi = surf.min(0), surf.max(0)
    for pose in scan.world_from_camera:
        v, f = _octahedra(pose[:3, 3][None], 0.08)
        meshes.append((v, f, (0.05, 0.05, 0.05)))
    # look from the side(s) without walls, from above
    outward = {"+x": (1, 0), "-x": (-1, 0), "+y": (0, 1), "-y": (0, -1)}
    wall_dir = np.sum([outward[s] for s in scene.walls], axis=0) if scene.walls else np.zeros(2)
    view = -wall_dir if np.linalg.norm(wall_dir) > 0 else np.array([1.0, -1.0])
    view = view / np.linalg.norm(view)
    centre = (lo + hi) / 2
    dist = 1.2 * 0.5 * float(np.linalg.norm(hi - lo)) / math.sin(math.radians(20.0))
    eye = tuple(centre + dist * np.array([view[0] * 0.6, view[1] * 0.6, 0.8]))
    img = render_mesh_parts(meshes, width, height, Camera(eye, tuple(centre), fov_deg=40.0),
                            RenderConfig(supersample=2))
    write_bytes_atomic(path, encode_image(img, "png"))
    return (f"room {scene.room_size[0]:.1f} x {scene.room_size[1]:.1f} m, walls {', '.join(scene.walls)}, "
            f"{len(scene.objects)} objects + {len(scene.clutter)} clutter items, 4 views at 640x480 with sensor "
            f"noise, {len(scan)} points ({int(scan.outlier.sum())} outliers, black), {drawn} drawn after "
            f"{voxel * 100:.0f} cm voxel thinning (outliers thinned at the same ratio)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="3 repeats (smoke run)")
    ap.add_argument("--no-image", action="store_true", help="skip docs/images/scene_scan.png")
    args = ap.parse_args(argv)
    repeats = 3 if args.quick else args.repeats
    rows = _bench(repeats)
    lines = header("Virtual scanner benchmark", script=__file__, argv=argv, libraries=("open3d", "numpy"),
                   preset=f"median of {repeats} runs after a warm-up; rooms and photos {max(3, repeats // 4)} runs")
    lines += [
        "Single-object scans use `scan_object` (builds the ray-casting scene each call, floor included); "
        "room scans use `scan_scene` (camera placement + scene build + all views).", "",
        "| what | resolution | model | scans/s | ms/scan | points/scan |",
        "|---|---|---|---:|---:|---:|",
    ]
    for what, res, model, rate, ms, pts in rows:
        lines.append(f"| {what} | {res} | {model} | {rate:.1f} | {ms:.1f} | {pts} |")
    if not args.no_image:
        desc = render_scene_preview(IMAGE)
        lines += ["", f"Preview `docs/images/scene_scan.png`: {desc}."]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(RESULTS, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
