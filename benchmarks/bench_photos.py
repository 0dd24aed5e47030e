"""Benchmark: photo sets -> point clouds (pycolmap SfM on the CPU + CPU densification).

    .venv/bin/python benchmarks/bench_photos.py [--quick] [--skip-real] [--threads N]

Synthetic: a rendered textured room with exact cameras (``synth.textures``): registered fraction,
camera-centre error after a similarity (Umeyama) alignment in % of the scene radius, gravity error,
point accuracy (distance to the true surface) and completeness (share of the surface the cameras saw,
sampled by a clean virtual scan from the same poses, with a reconstructed point within 1 % of the
scene radius), sparse and densified.

Real (``shared/data/photos``): sceaux_castle (11 photos, K.txt) and statue (9 photos): registered
fraction, points, time; and our overhead over plain pycolmap with the same settings, run side by
side in this process (ratio of wall times; goal <= 1.2x). Results go to benchmarks/results/photos.md
(atomically). The dev machine has 2 cores shared with other engineers, so absolute times move with
their load; the overhead ratio is measured back to back.
"""
from __future__ import annotations

import argparse
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from scan2cad_jrd.io.atomic import write_text_atomic
from scan2cad_jrd.paths import shared_root
from scan2cad_jrd.photos import DenseConfig, ReconstructConfig, reconstruct
from scan2cad_jrd.photos.evaluate import accuracy_completeness, camera_centre_errors
from scan2cad_jrd.photos.intrinsics import colmap_camera_from_K, find_intrinsics_file, read_intrinsics

from provenance import header

RESULTS = Path(__file__).resolve().parent / "results" / "photos.md"


# ------------------------------------------------------------------------------------------ synthetic


def _synthetic(work: Path, n_views: int, width: int, threads: int) -> Dict[str, float]:
    from scan2cad_jrd.synth.cameras import PinholeIntrinsics
    from scan2cad_jrd.synth.noise import NoiseConfig
    from scan2cad_jrd.synth.scanner import ScannerConfig, scan_meshes
    from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene, room_cameras
    from scan2cad_jrd.synth.textures import write_photo_set

    scene = compose_scene(SceneConfig(n_walls_range=(4, 4), n_objects_range=(3, 4), room_size_range=(4.0, 4.5)), seed=0)
    cams = room_cameras(scene, n_views, seed=1, arc_deg=90.0)
    intr = PinholeIntrinsics.from_fov(width, width * 3 // 4, 70.0)
    t = time.perf_counter()
    write_photo_set(work / "synthetic", scene, cams, intr, seed=3)
    t_render = time.perf_counter() - t
    meshes = scene.labelled_meshes()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    v = np.concatenate([m.vertices for m in meshes])
    f = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
    radius = 0.5 * float(np.linalg.norm(v.max(0) - v.min(0)))
    seen = scan_meshes(meshes, cams, ScannerConfig(width=width // 2, height=width * 3 // 8, fov_x_deg=70.0,
                                                   noise=NoiseConfig.clean(), max_range=50.0)).points
    truth = {f"{i:03d}.jpg": c for i, c in enumerate(cams)}

    cfg = ReconstructConfig(max_image_size=width, num_threads=threads, dense=DenseConfig(max_image_size=width))
    t = time.perf_counter()
    r = reconstruct(work / "synthetic", work / "synthetic_out", cfg)
    wall = time.perf_counter() - t
    al = camera_centre_errors(np.stack([c.centre for c in r.cameras]), np.stack([truth[c.name][:3, 3] for c in r.cameras]))
    m = al.gt_from_sfm
    thr = 0.01 * radius
    row: Dict[str, float] = {
        "images": n_views, "size": f"{width}x{width * 3 // 4}", "render_s": t_render, "wall_s": wall,
        "registered": r.report.registered_fraction, "cam_err_max_pct": 100 * al.errors.max() / radius,
        "cam_err_mean_pct": 100 * al.errors.mean() / radius, "focal_err_pct": 100 * abs(r.cameras[0].K[0, 0] / intr.fx - 1),
        "radius_m": radius, "threshold_m": thr,
    }
    for name, cloud in (("sparse", r.sparse_cloud), ("dense", r.dense_cloud)):
        pts = cloud.points @ m[:3, :3].T + m[:3, 3]
        acc = accuracy_completeness(pts, v, f, seen, thr)
        row.update({f"{name}_points": len(pts), f"{name}_acc_median_m": acc.accuracy_median,
                    f"{name}_acc_mean_m": acc.accuracy_mean, f"{name}_inliers": acc.inlier_fraction,
                    f"{name}_completeness": acc.completeness})
    true_up = np.linalg.solve(m[:3, :3], [0.0, 0.0, 1.0])
    ang = lambda u: float(np.degrees(np.arccos(np.clip(u @ true_up / np.linalg.norm(true_up), -1, 1))))  # noqa: E731
    row["gravity_cameras_deg"] = ang(r.gravity.up_from_cameras)
    row["gravity_final_deg"] = ang(r.gravity.up_sfm)
    row["timings"] = json.dumps({k: round(v, 2) for k, v in r.report.timings.items()})
    return row


# ------------------------------------------------------------------------------------------ real


def _plain_pycolmap(image_dir: Path, out: Path, max_image_size: int, max_features: int, threads: int,
                    K: Optional[np.ndarray], seed: int = 0) -> Dict[str, float]:
    """The same SfM with bare pycolmap calls (the baseline of the overhead ratio)."""
    import pycolmap

    out.mkdir(parents=True, exist_ok=True)
    db = out / "database.db"
    t0 = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    if K is not None:
        reader.camera_model, reader.camera_params = colmap_camera_from_K(K)
    else:
        reader.camera_model = "SIMPLE_RADIAL"
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size, ext.num_threads, ext.use_gpu = max_image_size, threads, False
    ext.sift.max_num_features = max_features
    names = sorted(p.name for p in image_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    pycolmap.extract_features(str(db), str(image_dir), image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads, mo.use_gpu = threads, False
    vo = pycolmap.TwoViewGeometryOptions()
    vo.ransac.random_seed = seed
    pycolmap.match_exhaustive(str(db), matching_options=mo, verification_options=vo, device=pycolmap.Device.cpu)
    po = pycolmap.IncrementalPipelineOptions()
    po.num_threads, po.random_seed = threads, seed
    po.mapper.random_seed = po.triangulation.random_seed = seed
    if K is not None:
        po.ba_refine_focal_length = po.ba_refine_principal_point = po.ba_refine_extra_params = False
        po.mapper.abs_pose_refine_focal_length = po.mapper.abs_pose_refine_extra_params = False
    models = pycolmap.incremental_mapping(str(db), str(image_dir), str(out / "sparse"), options=po)
    wall = time.perf_counter() - t0
    best = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    return {"wall_s": wall, "registered": 0 if best is None else best.num_reg_images(),
            "points": 0 if best is None else best.num_points3D(),
            "reproj_px": 0.0 if best is None else best.compute_mean_reprojection_error()}


def _real(name: str, image_dir: Path, work: Path, threads: int, max_image_size: int) -> Dict[str, float]:
    for p in image_dir.iterdir():  # warm the file cache so neither run pays for the first read
        if p.is_file():
            p.read_bytes()
    k_file = find_intrinsics_file(image_dir)
    K = read_intrinsics(k_file) if k_file else None
    # plain, ours, plain again: the ratio uses the mean of the two plain runs around ours, so a
    # change in the other engineers' load during the run biases it less.
    plain = _plain_pycolmap(image_dir, work / f"{name}_plain", max_image_size, 4096, threads, K)
    cfg = ReconstructConfig(max_image_size=max_image_size, max_features=4096, num_threads=threads, densify=False,
                            reuse_existing=False)
    t = time.perf_counter()
    ours = reconstruct(image_dir, work / f"{name}_ours", cfg)
    wall = time.perf_counter() - t
    plain2 = _plain_pycolmap(image_dir, work / f"{name}_plain2", max_image_size, 4096, threads, K)
    plain_wall = 0.5 * (plain["wall_s"] + plain2["wall_s"])
    rep = ours.report
    # Densification alone, on the model just made (reused, so only the dense step runs).
    dense_cfg = ReconstructConfig(max_image_size=max_image_size, num_threads=threads, densify=True)
    t = time.perf_counter()
    dense = reconstruct(image_dir, work / f"{name}_ours", dense_cfg)
    t_dense = time.perf_counter() - t
    return {
        "images": rep.n_found, "registered": rep.n_registered, "registered_fraction": rep.registered_fraction,
        "camera": f"{rep.camera_model} ({rep.intrinsics})", "points": rep.points_sparse,
        "reproj_px": rep.mean_reprojection_error, "track_len": rep.mean_track_length, "wall_s": wall,
        "plain_wall_s": plain_wall, "plain_runs_s": f"{plain['wall_s']:.1f} / {plain2['wall_s']:.1f}",
        "plain_registered": plain["registered"], "plain_points": plain["points"],
        "plain_reproj_px": plain["reproj_px"], "overhead_ratio": wall / plain_wall,
        "dense_points": dense.report.points_dense, "dense_s": dense.report.timings.get("densify", 0.0),
        "dense_rerun_wall_s": t_dense, "gravity": ours.gravity.method if ours.gravity else "-",
        "timings": json.dumps({k: round(v, 2) for k, v in rep.timings.items()}),
    }


# ------------------------------------------------------------------------------------------ report


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _table(rows: List[Dict], keys: List[str], first: str) -> List[str]:
    lines = [f"| {first} | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
    for name, row in rows:
        lines.append(f"| {name} | " + " | ".join(_fmt(row.get(k, "")) for k in keys) + " |")
    return lines


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="8 small synthetic photos, statue only")
    ap.add_argument("--skip-real", action="store_true", help="synthetic only")
    ap.add_argument("--threads", type=int, default=-1, help="COLMAP threads (-1: all cores)")
    ap.add_argument("--max-image-size", type=int, default=1600, help="SIFT image size for the real sets")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    work = Path(tempfile.mkdtemp(prefix="bench_photos_"))
    t_all = time.perf_counter()
    try:
        n, w = (8, 320) if args.quick else (12, 640)
        syn = _synthetic(work, n, w, args.threads)
        print("synthetic:", json.dumps(syn, default=float, indent=1))
        real: List = []
        photos = shared_root() / "data" / "photos"
        if not args.skip_real and photos.is_dir():
            for name in (("statue",) if args.quick else ("sceaux_castle", "statue")):
                if (photos / name).is_dir():
                    row = _real(name, photos / name, work, args.threads, args.max_image_size)
                    print(f"{name}:", json.dumps(row, default=float, indent=1))
                    real.append((name, row))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    total = time.perf_counter() - t_all

    lines = header("Photos -> point clouds (pycolmap SfM on the CPU, CPU densification)", script=__file__, argv=argv,
                   libraries=("pycolmap",), notes=[f"wall time: {total:.0f} s in all"],
                   preset="SIFT 4096 features, exhaustive matching, incremental mapping, one shared camera; real sets "
                   f"at max image size {args.max_image_size}, densification at 640 px")
    lines += [
        "## Synthetic room (rendered, exact cameras)", "",
        "Camera error: centre distance after a similarity alignment to the true cameras, % of the scene",
        "radius (half the room's bounding-box diagonal). Accuracy: distance of the points to the true",
        "surface; inliers: share within 1 % of the radius; completeness: share of the surface the cameras",
        "saw (a clean virtual scan from the same poses) with a point within 1 % of the radius.", "",
    ]
    keys = ["images", "size", "registered", "cam_err_max_pct", "cam_err_mean_pct", "focal_err_pct",
            "gravity_cameras_deg", "gravity_final_deg", "wall_s"]
    lines += _table([("synthetic", syn)], keys, "set") + [""]
    keys2 = ["points", "acc_median_m", "acc_mean_m", "inliers", "completeness"]
    rows2 = [(c, {k: syn[f"{c}_{k}"] for k in keys2}) for c in ("sparse", "dense")]
    lines += _table(rows2, keys2, "cloud") + ["", f"Radius {syn['radius_m']:.3f} m, threshold {syn['threshold_m']:.4f} m; "
                                               f"step times {syn['timings']}.", ""]
    if real:
        lines += ["## Real photo sets", "",
                  "ours = `reconstruct(..., densify=False)` (checks, SfM, point filter, PLY + JSON outputs, gravity);",
                  "plain = the same pycolmap calls and options without our code, run just before and just after",
                  "it (plain_wall_s is their mean; overhead_ratio = wall_s / plain_wall_s).", ""]
        keys3 = ["images", "registered", "camera", "points", "reproj_px", "track_len", "wall_s", "plain_wall_s",
                 "plain_runs_s", "overhead_ratio", "plain_registered", "plain_points", "dense_points", "dense_s"]
        lines += _table(real, keys3, "set") + [""]
        lines += [f"- {name}: step times {row['timings']}" for name, row in real] + [""]
    write_text_atomic(RESULTS, "\n".join(lines) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
