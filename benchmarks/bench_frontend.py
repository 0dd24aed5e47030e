"""Benchmark of the scan front-end on generated rooms and the real PCL depth scans; prints the numbers
and writes them to benchmarks/results/frontend.md (atomically), with PNG previews in docs/images/.

    .venv/bin/python benchmarks/bench_frontend.py [--rooms 50] [--big-points 20000000] [--quick]

Generated rooms (``synth.scenes.compose_scene`` + ``scan_scene``, 3 views at 320x240 with the sensor
noise model) are put in a random frame: even rooms a random rigid motion (tilt up to 30 deg, any
yaw; up hint "+z"), odd rooms only their first view, in that camera's frame (x right, y down,
z forward; automatic hint). Measured against the scanner's ground truth: outlier removal (on the voxel-downsampled
points, where the outlier tests run), floor normal error, instance precision / recall at IoU 0.5 and
the merge rate (with and without the split pass), yaw with the reference template scorer, and stage
timings on a ~300k-point scan. The real scans (camera frame, NaN holes) go through denoise, support
and segmentation; their instances are rendered by an orthographic z-buffered splat. Every scan goes
through the steps of the one front-end chain (``frontend.process``: ``denoise_step``,
``support_step``, ``segment_step``, ``canonicalise_step``), as ``process_scan`` and the pipeline's
stages run them; the benchmark's scans are in metres (``units = "m"``).
"""
from __future__ import annotations

import argparse
import colorsys
import io
import statistics
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from scan2cad_jrd.frontend import (
    CanonicaliseStepConfig,
    DenoiseConfig,
    DenoiseStepConfig,
    SegmentStepConfig,
    SupportStepConfig,
    TemplateChamferScorer,
    canonicalise_step,
    denoise,
    denoise_step,
    estimate_yaw,
    segment_step,
    support_step,
    voxel_representatives,
)
from scan2cad_jrd.frontend.segment import SegmentConfig
from scan2cad_jrd.frontend.support import SupportConfig
from scan2cad_jrd.frontend.units import UnitsConfig
from scan2cad_jrd.frontend.yaw import YawConfig, wrap_angle
from scan2cad_jrd.geometry.canonical import normalize_points
from scan2cad_jrd.geometry.transforms import apply_transform, rotation_z
from scan2cad_jrd.io.atomic import write_bytes_atomic, write_text_atomic
from scan2cad_jrd.paths import shared_root
from scan2cad_jrd.structures import PointCloud

from provenance import header

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "frontend.md"
IMAGES = ROOT / "docs" / "images"

ROOM_DENOISE = DenoiseStepConfig(units=UnitsConfig(units="m"), filter=DenoiseConfig(voxel_size=0.01))
ROOM_SUPPORT_WORLD = SupportStepConfig(detect=SupportConfig(up_hint="+z"))
ROOM_SUPPORT_CAMERA = SupportStepConfig()
ROOM_SEGMENT = SegmentStepConfig()
PCL_DENOISE = DenoiseStepConfig(units=UnitsConfig(units="m"), filter=DenoiseConfig(voxel_size=0.01))
PCL_SUPPORT = SupportStepConfig(detect=SupportConfig(distance_threshold=0.02))
PCL_SEGMENT = SegmentStepConfig(cluster=SegmentConfig(eps=0.03))


class ChainRun(NamedTuple):
    """One scan through the chain's first three steps: den (denoise result: kept_index into the
    scan, cloud in metres), sup (the planes), off (the support removal: kept_index into den.cloud),
    g (the segmented cloud, gravity frame), seg (the segmentation of g), frame (units + gravity)."""

    den: object
    sup: object
    off: object
    g: PointCloud
    seg: object
    frame: object


def run_chain(cloud: PointCloud, denoise_cfg, support_cfg, segment_cfg) -> ChainRun:
    """``cloud`` through denoise_step, support_step and segment_step (the front-end chain)."""
    d = denoise_step(cloud, denoise_cfg)
    den_cloud = cloud.select(d.result.kept_index)
    s = support_step(den_cloud, d.frame, support_cfg)
    g = segment_step(den_cloud.select(s.removal.kept_index), s.frame, segment_cfg)
    return ChainRun(d.result, s.support, s.removal, g.cloud, g.result, s.frame)


# ------------------------------------------------------------------------------------------- helpers


def _palette(n: int) -> np.ndarray:
    g = 0.6180339887498949
    return np.array([colorsys.hsv_to_rgb((0.08 + i * g) % 1.0, 0.75, 0.95) for i in range(n)]).reshape(n, 3)


def splat(points: np.ndarray, labels: np.ndarray, size=(800, 560), azim_deg: float = -60.0,
          elev_deg: float = 35.0, colors: np.ndarray = None) -> np.ndarray:
    """(H, W, 3) uint8 orthographic z-buffered splat of ``points`` (N, 3, Z up).

    labels (N,) : >= 0 instance colours, -1 dark grey (noise / dropped), -2 light grey (floor, walls).
    colors : (N, 3) float RGB in [0, 1] instead of the label colours (labels then only order nothing).
    A hand-written splat: the shared renderer draws meshes, and one pixel per point is all this needs.
    """
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    fwd = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    u, v, depth = points @ right, points @ up, points @ fwd
    w, h = size
    span = max(np.ptp(u) / (w - 20), np.ptp(v) / (h - 20), 1e-9)
    ox, oy = (w - np.ptp(u) / span) / 2, (h - np.ptp(v) / span) / 2  # centred
    px = ((u - u.min()) / span + ox).astype(np.int64)
    py = (h - 1 - oy - (v - v.min()) / span).astype(np.int64)
    ids = np.unique(labels[labels >= 0])
    col = np.full((len(points), 3), 0.45)
    col[labels == -2] = 0.82
    col[labels >= 0] = _palette(len(ids))[np.searchsorted(ids, labels[labels >= 0])]
    if colors is not None:
        col = np.asarray(colors, np.float64).copy()
    col *= (0.7 + 0.3 * (depth.max() - depth) / max(np.ptp(depth), 1e-9))[:, None]
    img = np.full((h, w, 3), 255, np.uint8)
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):  # 2x2 splats, nearest point per pixel wins
        x, y = np.clip(px + dx, 0, w - 1), np.clip(py + dy, 0, h - 1)
        pix = y * w + x
        order = np.lexsort((depth, pix))
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
        if dx or dy:  # only fill pixels no point covers directly
            free = np.all(img.reshape(-1, 3)[pix[first]] == 255, axis=1)
            first = first[free]
        img.reshape(-1, 3)[pix[first]] = (col[first] * 255).astype(np.uint8)
    return img


def _png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    write_bytes_atomic(path, buf.getvalue())


def _iou(pred, truth: np.ndarray, gt_ids: np.ndarray) -> np.ndarray:
    """(G, P) IoU of ground-truth labels ``truth`` (N,) for ``gt_ids`` against predicted index sets."""
    sizes = np.array([np.sum(truth == g) for g in gt_ids])
    out = np.zeros((len(gt_ids), len(pred)))
    for j, p in enumerate(pred):
        lab = truth[p]
        inter = np.array([np.sum(lab == g) for g in gt_ids])
        out[:, j] = inter / (sizes + len(p) - inter)
    return out


def _merges(pred, truth: np.ndarray, gt_ids: np.ndarray) -> int:
    """Ground-truth instances sharing a prediction that holds >= half of them and of another one."""
    sizes = np.array([np.sum(truth == g) for g in gt_ids])
    merged = np.zeros(len(gt_ids), bool)
    for p in pred:
        lab = truth[p]
        frac = np.array([np.sum(lab == g) for g in gt_ids]) / np.maximum(sizes, 1)
        hit = frac >= 0.5
        if hit.sum() >= 2:
            merged |= hit
    return int(merged.sum())


def _camera_frame(scan) -> np.ndarray:
    """(4, 4) camera_from_world of the scan's first view."""
    return np.linalg.inv(scan.world_from_camera[0])


def _random_rigid(rng: np.random.Generator, max_tilt_deg: float = 30.0) -> np.ndarray:
    yaw = rng.uniform(-np.pi, np.pi)
    tilt = np.radians(rng.uniform(0, max_tilt_deg))
    phi = rng.uniform(0, 2 * np.pi)
    r_tilt = Rotation.from_rotvec(tilt * np.array([np.cos(phi), np.sin(phi), 0.0])).as_matrix()  # about a horizontal axis
    m = np.eye(4)
    m[:3, :3] = r_tilt @ rotation_z(yaw)
    m[:3, 3] = rng.uniform(-3, 3, 3)
    return m


# --------------------------------------------------------------------------------------------- rooms


def bench_rooms(n_rooms: int, preview: bool) -> dict:
    from scan2cad_jrd.synth.scanner import ScannerConfig
    from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene, scan_scene

    acc = {k: [] for k in ("floor_err_world", "floor_err_camera", "out_prec", "out_rec", "out_before", "out_after")}
    counts = {"gt": 0, "gt_furniture": 0, "pred": 0, "pred_ok": 0, "gt_ok": 0, "gt_furn_ok": 0, "merged": 0,
              "pred_nosplit": 0, "pred_ok_nosplit": 0, "gt_ok_nosplit": 0, "merged_nosplit": 0, "n_split": 0,
              "n_merged_floating": 0, "walls_true": 0, "walls_found": 0, "points": 0, "gt_seg": 0, "gt_seg_ok": 0,
              "walls_true_rigid": 0, "walls_found_rigid": 0}
    yaw = {"n": 0, "ok": 0, "ok_sym": 0, "ambiguous": 0}
    times = []
    yaw_cfg = YawConfig(n_hypotheses=12)
    for i in range(n_rooms):
        seed = 1000 + i
        scene = compose_scene(SceneConfig(), seed=seed)
        ss = scan_scene(scene, n_views=3, config=ScannerConfig(width=320, height=240), seed=seed)
        camera = i % 2 == 1
        # A camera-frame scan is one depth image: its own points only (a fused multi-view scan lives in
        # a world frame).
        world = (ss.scan.select(ss.scan.view == 0) if camera else ss.scan).to_point_cloud()
        input_from_world = _camera_frame(ss.scan) if camera else _random_rigid(np.random.default_rng(seed))
        cloud = world.transformed(input_from_world)
        counts["points"] += len(cloud)
        t0 = time.perf_counter()
        run = run_chain(cloud, ROOM_DENOISE, ROOM_SUPPORT_CAMERA if camera else ROOM_SUPPORT_WORLD, ROOM_SEGMENT)
        den, sup, off, seg = run.den, run.sup, run.off, run.seg
        times.append(time.perf_counter() - t0)
        no_split = replace(ROOM_SEGMENT, cluster=replace(ROOM_SEGMENT.cluster, split=False))
        seg0 = segment_step(cloud.select(den.kept_index[off.kept_index]), run.frame, no_split).result
        # outliers, on the voxel representatives (where the outlier tests run)
        reps = voxel_representatives(cloud.points, ROOM_DENOISE.filter.voxel_size, ROOM_DENOISE.filter.chunk_points)
        removed = np.setdiff1d(reps, den.kept_index)
        out = cloud.attributes["outlier"]
        acc["out_prec"].append(float(out[removed].mean()) if len(removed) else 1.0)
        acc["out_rec"].append(float(out[removed].sum() / max(out[reps].sum(), 1)))
        acc["out_before"].append(float(out[reps].mean()))
        acc["out_after"].append(float(out[den.kept_index].mean()))
        up_true = input_from_world[:3, :3] @ [0.0, 0.0, 1.0]
        err = float(np.degrees(np.arccos(np.clip(sup.up @ up_true, -1, 1))))
        acc["floor_err_camera" if camera else "floor_err_world"].append(err)
        counts["walls_true"] += len(scene.walls)
        counts["walls_found"] += len(sup.wall_planes)
        if not camera:
            counts["walls_true_rigid"] += len(scene.walls)
            counts["walls_found_rigid"] += len(sup.wall_planes)
        # instances, on the denoised cloud
        truth = den.cloud.attributes["instance"]
        ids, sizes = np.unique(truth[truth >= 0], return_counts=True)
        gt_ids = ids[sizes >= ROOM_SEGMENT.cluster.min_cluster_points]
        furniture = gt_ids < len(scene.objects)
        for key, result in (("", seg), ("_nosplit", seg0)):
            pred = [off.kept_index[p] for p in result.instances]
            iou = _iou(pred, truth, gt_ids)
            counts["pred" + key] += len(pred)
            counts["pred_ok" + key] += int(np.sum(iou.max(0) >= 0.5)) if iou.size else 0
            counts["gt_ok" + key] += int(np.sum(iou.max(1) >= 0.5)) if iou.size else 0
            counts["merged" + key] += _merges(pred, truth, gt_ids)
            if not key:
                counts["gt_furn_ok"] += int(np.sum(iou.max(1)[furniture] >= 0.5)) if iou.size else 0
                iou_main = iou
        # the same on the cloud that was segmented (floor/walls removed): segmentation on its own
        t_seg = truth[off.kept_index]
        ids_s, sizes_s = np.unique(t_seg[t_seg >= 0], return_counts=True)
        gt_s = ids_s[sizes_s >= ROOM_SEGMENT.cluster.min_cluster_points]
        iou_s = _iou(seg.instances, t_seg, gt_s)
        counts["gt_seg"] += len(gt_s)
        counts["gt_seg_ok"] += int(np.sum(iou_s.max(1) >= 0.5)) if iou_s.size else 0
        counts["gt"] += len(gt_ids)
        counts["gt_furniture"] += int(furniture.sum())
        counts["n_split"] += seg.n_split
        counts["n_merged_floating"] += seg.n_merged
        # yaw with the reference scorer: template = the complete ground-truth object, canonical pose
        world_from_gravity_rot = (sup.gravity_from_input @ input_from_world)[:3, :3]
        phi = float(np.arctan2(world_from_gravity_rot[1, 0], world_from_gravity_rot[0, 0]))
        best = iou_main.argmax(1) if iou_main.size else np.zeros(0, int)
        for gi, g_id in enumerate(gt_ids):
            if g_id >= len(scene.objects) or not iou_main.size or iou_main[gi, best[gi]] < 0.5:
                continue
            obj = scene.objects[int(g_id)]
            tmpl = normalize_points(apply_transform(np.linalg.inv(obj.world_from_object), obj.gt_points))[0]
            idx = off.kept_index[seg.instances[best[gi]]]
            pts_g = apply_transform(sup.gravity_from_input, den.cloud.points[idx])
            res = estimate_yaw(pts_g, TemplateChamferScorer(tmpl), yaw_cfg)
            e = abs(float(wrap_angle(res.yaw + obj.yaw + phi)))
            yaw["n"] += 1
            yaw["ok"] += e <= np.radians(20)
            yaw["ok_sym"] += min(e, np.pi - e) <= np.radians(20)
            yaw["ambiguous"] += res.ambiguous
        if preview and i == 0:
            lab = np.full(len(den.cloud), -2)
            lab[off.kept_index] = seg.labels
            gt_lab = np.where(truth >= 0, truth, -2)
            pts = apply_transform(sup.gravity_from_input, den.cloud.points)
            img = np.concatenate([splat(pts, gt_lab, (640, 480)), splat(pts, lab, (640, 480))], axis=1)
            _png(IMAGES / "frontend_synth_room.png", img)
        print(f"  room {i:2d} ({'camera' if camera else 'rigid '}): {len(cloud):6d} pts, floor err {err:.2f} deg, "
              f"walls {len(sup.wall_planes)}/{len(scene.walls)}, {len(gt_ids)} gt / {len(seg)} pred, {times[-1]:.1f} s",
              flush=True)
    return {"acc": acc, "counts": counts, "yaw": yaw, "times": times}


# --------------------------------------------------------------------------------------- stage times


def bench_stage_times(repeats: int) -> dict:
    from scan2cad_jrd.synth.scanner import ScannerConfig
    from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene, scan_scene

    scene = compose_scene(SceneConfig(n_walls_range=(2, 2), n_objects_range=(5, 5)), seed=77)
    ss = scan_scene(scene, n_views=1, config=ScannerConfig(width=640, height=512), seed=77)
    cloud = ss.scan.to_point_cloud()
    # the chain's steps (frontend.process), with the unit detection on as in the pipeline
    rows = {k: [] for k in ("denoise_step (units + denoise)", "support_step (planes + removal)", "segment_step",
                            "canonicalise_step", "canonicalise_step with yaw (template scorer)")}
    keys = list(rows)
    n_obj = 0
    scorer = TemplateChamferScorer(normalize_points(scene.objects[0].gt_points)[0])
    for _ in range(repeats):
        t = time.perf_counter()
        d = denoise_step(cloud, replace(ROOM_DENOISE, units=UnitsConfig()))
        den = d.result
        rows[keys[0]].append(time.perf_counter() - t)
        t = time.perf_counter()
        den_cloud = cloud.select(den.kept_index)
        s = support_step(den_cloud, d.frame, ROOM_SUPPORT_WORLD)
        rows[keys[1]].append(time.perf_counter() - t)
        t = time.perf_counter()
        g = segment_step(den_cloud.select(s.removal.kept_index), s.frame, ROOM_SEGMENT)
        rows[keys[2]].append(time.perf_counter() - t)
        pts = [den_cloud.points[s.removal.kept_index[i]] for i in g.instances]
        t = time.perf_counter()
        objs = canonicalise_step(pts, s.frame, CanonicaliseStepConfig()).objects
        rows[keys[3]].append(time.perf_counter() - t)
        t = time.perf_counter()
        canonicalise_step(pts, s.frame, CanonicaliseStepConfig(), yaw_scorer=scorer,
                          yaw_config=YawConfig(n_hypotheses=12))
        rows[keys[4]].append(time.perf_counter() - t)
        n_obj = len(objs)
    return {"points": len(cloud), "after_denoise": len(den.cloud), "objects": n_obj,
            "median": {k: statistics.median(v) for k, v in rows.items()}}


# ---------------------------------------------------------------------------------------- big clouds


def bench_big(n: int) -> dict:
    rng = np.random.default_rng(0)
    side = np.sqrt(n / 20_000_000) * np.array([20.0, 15.0])  # same density whatever n
    pts = np.empty((n, 3))
    pts[:, :2] = rng.random((n, 2)) * side
    pts[:, 2] = rng.normal(0, 0.003, n)
    cloud = PointCloud(pts)
    del pts
    tracemalloc.start()
    t = time.perf_counter()
    res = denoise(cloud, DenoiseConfig(voxel_size=0.02, chunk_points=1_000_000))
    el = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"n": n, "counts": res.counts, "seconds": el, "peak_mb": peak / 1e6, "input_mb": n * 24 / 1e6}


# ---------------------------------------------------------------------------------------- real scans


def bench_pcl(preview: bool) -> list:
    from scan2cad_jrd.io.points import read_points

    folder = shared_root() / "data" / "scans" / "pcl"
    if not folder.is_dir():
        print(f"  real scans not found at {folder}: skipped")
        return []
    rows = []
    for path in sorted(folder.glob("*.pcd")):
        cloud = read_points(path)
        t = time.perf_counter()
        d = denoise_step(cloud, PCL_DENOISE)
        den = d.result
        t_den = time.perf_counter() - t
        t = time.perf_counter()
        den_cloud = cloud.select(den.kept_index)
        s = support_step(den_cloud, d.frame, PCL_SUPPORT)
        sup, off = s.support, s.removal
        t_sup = time.perf_counter() - t
        t = time.perf_counter()
        seg = segment_step(den_cloud.select(off.kept_index), s.frame, PCL_SEGMENT).result
        t_seg = time.perf_counter() - t
        big = sorted((len(i) for i in seg.instances), reverse=True)
        rows.append({
            "scan": path.stem, "points": len(cloud), "denoised": len(den.cloud), "kind": sup.support_kind,
            "method": sup.method, "up": np.round(sup.up, 3).tolist(), "walls": len(sup.wall_planes),
            "tables": len(sup.table_planes), "instances": len(seg), "largest": big[:5], "n_split": seg.n_split,
            "warnings": sup.warnings + seg.warnings, "t": (t_den, t_sup, t_seg),
        })
        if preview:
            lab = np.full(len(den.cloud), -2)
            lab[off.kept_index] = seg.labels
            pts = apply_transform(sup.gravity_from_input, den.cloud.points)
            _png(IMAGES / f"frontend_{path.stem}.png", splat(pts, lab, (800, 560), azim_deg=-100.0, elev_deg=40.0))
        r = rows[-1]
        print(f"  {path.stem}: {r['points']} pts -> {r['denoised']}, {r['kind']} ({r['method']}), up {r['up']}, "
              f"{r['walls']} walls, {r['instances']} instances, {sum(r['t']):.1f} s", flush=True)
    return rows


# -------------------------------------------------------------------------------------------- report


def _pct(a, b) -> str:
    return f"{100.0 * a / b:.1f} %" if b else "n/a"


def report(args, rooms, stages, big, pcl, wall: float) -> str:
    L = header("Scan front-end benchmark", script=__file__, libraries=("open3d", "numpy"),
               preset="rooms — the steps of `frontend.process`: `DenoiseStepConfig(filter=DenoiseConfig(voxel_size=0.01))` (statistical 20 / 2.0), `SupportStepConfig()` (threshold "
               "2 cm, up hint \"+z\" for rigid frames, automatic for camera frames), `SegmentStepConfig()` (eps 5 cm, "
               "adaptive); PCL scans — voxel 1 cm, threshold 2 cm, eps 3 cm",
               notes=[f"wall time: {wall:.0f} s in all"])
    if rooms:
        a, c, y = rooms["acc"], rooms["counts"], rooms["yaw"]
        fw, fc = np.array(a["floor_err_world"]), np.array(a["floor_err_camera"])
        L += [f"## Generated rooms ({len(rooms['times'])} rooms, `synth.scenes`, 3 views at 320x240 with sensor noise, "
              f"odd rooms one view in its camera frame, {c['points'] / len(rooms['times']):.0f} points per room on average)", "",
              "| measure | value |", "|---|---:|",
              f"| outlier removal precision (removed points that are outliers), mean over rooms | {np.mean(a['out_prec']):.3f} |",
              f"| outlier removal recall (outliers among the voxel points that are removed) | {np.mean(a['out_rec']):.3f} |",
              f"| outlier fraction before / after denoising | {np.mean(a['out_before']):.4f} / {np.mean(a['out_after']):.4f} |",
              f"| floor normal error, rigid frames (deg): median / max | {np.median(fw):.3f} / {fw.max():.3f} |",
              f"| floor normal error, camera frames (deg): median / max | {np.median(fc):.3f} / {fc.max():.3f} |",
              f"| rooms with floor error < 2 deg | {np.sum(np.r_[fw, fc] < 2)} / {len(fw) + len(fc)} |",
              f"| walls found / walls in the scenes (all rooms; 3-view rooms only) | {c['walls_found']} / {c['walls_true']}; "
              f"{c['walls_found_rigid']} / {c['walls_true_rigid']} |",
              f"| instance recall @ IoU 0.5 (all {c['gt']} visible GT instances incl. clutter) | {_pct(c['gt_ok'], c['gt'])} |",
              f"| instance recall @ IoU 0.5 (furniture only, {c['gt_furniture']}) | {_pct(c['gt_furn_ok'], c['gt_furniture'])} |",
              f"| instance precision @ IoU 0.5 ({c['pred']} predictions) | {_pct(c['pred_ok'], c['pred'])} |",
              f"| instance recall @ IoU 0.5 on the segmented cloud (floor/walls removed; {c['gt_seg']} GT) | "
              f"{_pct(c['gt_seg_ok'], c['gt_seg'])} |",
              f"| merge rate (GT instances sharing one prediction) | {_pct(c['merged'], c['gt'])} |",
              f"| without the split pass: recall / precision / merge rate | {_pct(c['gt_ok_nosplit'], c['gt'])} / "
              f"{_pct(c['pred_ok_nosplit'], c['pred_nosplit'])} / {_pct(c['merged_nosplit'], c['gt'])} |",
              f"| pieces split off / clusters merged back (floating tops, small fragments) | {c['n_split']} / "
              f"{c['n_merged_floating']} |",
              f"| yaw within 20 deg, reference template scorer ({y['n']} matched furniture objects) | {_pct(y['ok'], y['n'])} |",
              f"| yaw within 20 deg modulo 180 deg (two-fold symmetric tables/cabinets) | {_pct(y['ok_sym'], y['n'])} |",
              f"| yaw results flagged ambiguous | {_pct(y['ambiguous'], y['n'])} |",
              f"| front-end time per room (denoise+support+segment), median | {statistics.median(rooms['times']):.2f} s |",
              "",
              "Walls: the cameras stand inside the room looking across it, so walls behind them are often not in "
              "the scan at all; the wall count is an upper bound. "
              "Objects in generated rooms never touch (footprints are kept apart), so merges come from clutter standing "
              "on tables and from floor/wall residue; the split pass takes clutter off table tops. The yaw row uses the "
              "complete ground-truth object as the template and the partial scan, without deformation (the real scorer "
              "retrieves and deforms), so it is a lower bound for the pluggable scorer's job.", ""]
    if stages:
        m = stages["median"]
        L += [f"## Front-end step times on one {stages['points']}-point scan (1 view 640x512, median of {args.repeats} runs; "
              f"{stages['after_denoise']} points after denoising, {stages['objects']} objects)", "",
              "| step (`frontend.process`) | seconds |", "|---|---:|"] + [f"| {k} | {v:.3f} |" for k, v in m.items()] + \
             [f"| total | {sum(m.values()):.3f} |", ""]
    if big:
        L += ["## Large cloud", "",
              f"`denoise` (voxel 2 cm, 1M-point chunks, statistical outlier test) on a generated {big['n']:,}-point "
              f"floor ({big['input_mb']:.0f} MB of coordinates): {big['seconds']:.1f} s, peak traced Python/numpy "
              f"memory {big['peak_mb']:.0f} MB (O(chunk + voxels), the input is not copied); counts {big['counts']}.", ""]
    if pcl:
        L += ["## Real depth scans (`shared/data/scans/pcl`, camera frame)", "",
              "| scan | points | after denoise | support | up (camera frame) | walls | instances | largest instances | denoise / support / segment s | notes |",
              "|---|---:|---:|---|---|---:|---:|---|---|---|"]
        for r in pcl:
            L.append(f"| {r['scan']} | {r['points']} | {r['denoised']} | {r['kind']} ({r['method']}) | {r['up']} | "
                     f"{r['walls']} | {r['instances']} | {r['largest']} | "
                     f"{' / '.join(f'{x:.2f}' for x in r['t'])} | {'; '.join(r['warnings']) or '-'} |")
        L += ["", "Previews: " + ", ".join(f"`docs/images/frontend_{r['scan']}.png`" for r in pcl)
              + " (gravity frame; instance colours, light grey = removed support, dark grey = noise/dropped)"
              + (", and `docs/images/frontend_synth_room.png` (room 0: ground truth left, found instances right)."
                 if rooms else "."), ""]
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--big-points", type=int, default=20_000_000)
    ap.add_argument("--quick", action="store_true", help="6 rooms, 2M-point big cloud, 1 repeat")
    ap.add_argument("--no-image", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.rooms, args.big_points, args.repeats = 6, 2_000_000, 1
    t0 = time.perf_counter()
    print(f"rooms ({args.rooms}):", flush=True)
    rooms = bench_rooms(args.rooms, not args.no_image) if args.rooms else None
    print("stage times:", flush=True)
    stages = bench_stage_times(args.repeats)
    print("  " + ", ".join(f"{k} {v:.3f} s" for k, v in stages["median"].items()), flush=True)
    print(f"big cloud ({args.big_points:,} points):", flush=True)
    big = bench_big(args.big_points) if args.big_points else None
    if big:
        print(f"  {big['seconds']:.1f} s, peak {big['peak_mb']:.0f} MB, {big['counts']}", flush=True)
    print("real scans:", flush=True)
    pcl = bench_pcl(not args.no_image)
    text = report(args, rooms, stages, big, pcl, time.perf_counter() - t0)
    write_text_atomic(RESULTS, text)
    print(text)


if __name__ == "__main__":
    main()
