"""Floor benchmark: floor tilt against a checked reference and the share of object points lost to
floor removal, on every real scan in shared/data/scans and on generated rooms, before (the flat
RANSAC floor with its noise band, ``SupportConfig(robust_floor=False, keep_columns=False)``, the
code as it was) and after (the defaults: the robust floor of ``frontend/floor.py``), side by side.
Writes benchmarks/results/floor.md (atomically) and docs/images/floor_scannet_side.png.

    .venv/bin/python benchmarks/bench_floor.py [--rooms 12] [--no-image]

References:

* ScanNet scene0000_00 (reconstructed mesh, Z up, per-vertex labels): planes fitted to the
  floor-labelled vertices (all of them by least squares, as asked; trimmed at 2.5 robust sigmas; and
  through per-0.5 m-cell medians). Objects are the annotated instances (not wall, floor, ceiling);
  "lost to floor removal" counts their vertices the floor removal drops (not those the wall removal
  drops). Objects lying flat on the floor (most of their points within 10 cm of it: a towel, a
  bathroom scale, the shower tray) are listed apart: no band can tell them from the floor.
* SUN RGB-D 000017 (upright depth frame, Z up by the dataset's gravity calibration): the +Z axis,
  and a plane fitted (trimmed) to the points outside the two ground-truth boxes (grown by 10 cm)
  lower than 15 cm above the floor's 1st height percentile: there is nothing else that low, and the
  floor measured that way rises by 6 cm across the view (1.3 deg from the dataset's +Z, checked by
  the lowest points in 25 cm strips: z -1.25 at x = -1.5 m, -1.18 at x = 1.5 m). Objects are the
  points inside the two boxes more than 3 sigma (at least 1 cm) above that plane.
* PCL depth clouds (camera frame, organised 640 x 480): a plane fitted to pixel rectangles that show
  only the support (picked by hand on the colour images: table or floor), trimmed at 2.5 robust
  sigmas. Objects are the points in hand-drawn pixel boxes around the objects (mug; three bottles;
  chair, box and bag) more than 3 sigma (at least 1 cm) above the support seen in a 20-pixel strip
  under each box (the sensor bends the far floor by a cm or more, so the plane is not the local
  level there), and of those the largest 2 cm-connected piece per box (the floor seen behind a
  bottle's top is not the bottle). milk_color is one
  segmented object with no support: all its points are object points.
* Generated rooms: ``synth.scenes`` rooms (3 views, sensor noise, world frame) and
  ``synth.floor_rooms`` rooms (3 and 5 cm thick floor tilted 1 deg and bent 1 deg, swivel chair,
  pedestal table, bin, cabinet), against their true floor and instance labels.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from bench_frontend import _png, splat
from provenance import header
from scan2cad_jrd.frontend import DenoiseConfig, SupportConfig, denoise, find_support
from scan2cad_jrd.geometry.planes import fit_plane
from scan2cad_jrd.frontend.support import support_mask
from scan2cad_jrd.io.atomic import write_text_atomic
from scan2cad_jrd.io.points import read_points
from scan2cad_jrd.io.scannet import SCANNET_CEILING, SCANNET_FLOOR, SCANNET_WALL, read_scannet_scene
from scan2cad_jrd.io.sunrgbd import read_sunrgbd_view
from scan2cad_jrd.paths import shared_root
from scan2cad_jrd.structures import PointCloud

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "floor.md"
IMAGES = ROOT / "docs" / "images"
DENOISE = DenoiseConfig(voxel_size=0.01)
CONFIGS = {"before": {"robust_floor": False, "keep_columns": False}, "after": {"keep_columns": True}}

# Hand-picked pixel rectangles (row0, row1, col0, col1) of the organised PCL clouds.
PCL_SUPPORT = {
    "table_scene_mug_stereo_textured": [(380, 470, 150, 630), (180, 230, 150, 300)],
    "milk_cartoon_all_small_clorox": [(300, 390, 200, 620)],
    "office1": [(405, 470, 262, 405)],
}
PCL_OBJECTS = {
    "table_scene_mug_stereo_textured": [(225, 390, 315, 505)],
    "milk_cartoon_all_small_clorox": [(130, 300, 75, 200), (55, 235, 225, 330), (65, 265, 395, 505)],
    "office1": [(340, 480, 150, 265), (370, 470, 478, 600), (395, 470, 410, 480)],
}


# ------------------------------------------------------------------------------------------- helpers


def trimmed_plane(points: np.ndarray, k: float = 2.5, rounds: int = 5):
    """Least-squares plane of ``points`` (K, 3), refitted ``rounds`` times on the points within
    ``k`` robust sigmas: ``(unit normal, d, robust sigma)``."""
    n, d = fit_plane(points)
    sigma = 0.0
    for _ in range(rounds):
        r = points @ n - d
        sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        keep = np.abs(r - np.median(r)) <= k * max(sigma, 1e-6)
        n, d = fit_plane(points[keep])
    return n, d, sigma


def cell_median_plane(points: np.ndarray, cell: float = 0.5, min_points: int = 10) -> np.ndarray:
    """Normal of the least-squares plane through the per-cell median heights of Z-up ``points``."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    cells, inv = np.unique(ij, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    med = np.array([np.median(points[inv == i, 2]) for i in range(len(cells))])
    ok = np.bincount(inv) >= min_points
    a = np.c_[(cells[ok] + 0.5) * cell, np.ones(ok.sum())]
    sx, sy, _ = np.linalg.lstsq(a, med[ok], rcond=None)[0]
    n = np.array([-sx, -sy, 1.0])
    return n / np.linalg.norm(n)


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b))))))


def removal(cloud: PointCloud, overrides: dict):
    """``(support result, floor-removed mask, wall/ceiling-removed mask, seconds)``."""
    t = time.perf_counter()
    sup = find_support(cloud, SupportConfig(**overrides))
    drop = support_mask(cloud.points, sup)
    seconds = time.perf_counter() - t
    walls = support_mask(cloud.points, replace(sup, floor_plane=None))
    return sup, drop & ~walls, walls, seconds


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _largest_component(points: np.ndarray, radius: float) -> np.ndarray:
    """(K,) bool: the points of ``points`` (K, 3) in its largest ``radius``-connected component."""
    if not len(points):
        return np.zeros(0, bool)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, lab = connected_components(graph, directed=False)
    return lab == np.bincount(lab).argmax()


def _pixel_mask(pixel: np.ndarray, rects) -> np.ndarray:
    row, col = pixel // 640, pixel % 640
    m = np.zeros(len(pixel), bool)
    for r0, r1, c0, c1 in rects:
        m |= (row >= r0) & (row < r1) & (col >= c0) & (col < c1)
    return m


# ------------------------------------------------------------------------------------------- ScanNet


def bench_scannet(folder: Path, image: bool) -> dict:
    scene = read_scannet_scene(folder)
    den = denoise(scene.cloud, DENOISE)
    pts, label, inst = den.cloud.points, den.cloud.attributes["label"], den.cloud.attributes["instance"]
    floor_pts = pts[label == SCANNET_FLOOR]
    n_lsq, _ = fit_plane(floor_pts)
    refs = {"least squares, all floor vertices": n_lsq, "trimmed at 2.5 sigma": trimmed_plane(floor_pts)[0],
            "through 0.5 m cell medians": cell_median_plane(floor_pts)}
    objects = (inst >= 0) & ~np.isin(label, [SCANNET_WALL, SCANNET_FLOOR, SCANNET_CEILING])
    ids = np.unique(inst[objects])
    low = {int(i): float(np.mean(pts[objects & (inst == i), 2] - np.median(floor_pts[:, 2]) < 0.10)) for i in ids}
    flat = [i for i in ids if low[int(i)] > 0.5]
    standing = objects & ~np.isin(inst, flat)
    out = {"n_points": len(pts), "n_floor": int(np.sum(label == SCANNET_FLOOR)), "n_objects": len(ids),
           "n_object_points": int(objects.sum()), "refs_from_z": {k: angle(v, [0, 0, 1]) for k, v in refs.items()},
           "flat": [f"{scene.instance_labels[int(i)]} ({int(np.sum(objects & (inst == i)))} pts)" for i in flat],
           "runs": {}}
    masks = {}
    for name, over in CONFIGS.items():
        sup, floor, walls, sec = removal(den.cloud, over)
        g = sup.gravity_from_input
        pg = pts @ g[:3, :3].T + g[:3, 3]
        level = sup.floor_surface.level_at(pg[:, :2]) if sup.floor_surface is not None else np.zeros(len(pg))
        above = (pg[:, 2] - level)[label == SCANNET_FLOOR]  # labelled floor above the removal surface
        per = {}
        for i in ids:
            m = objects & (inst == i)
            if np.mean(pg[m, 2] - level[m] < 0.15) > 0.0:  # objects reaching down to the floor
                per[f"{int(i)} {scene.instance_labels[int(i)]}"] = float(np.mean(floor[m]))
        out["runs"][name] = {
            "tilt": {k: angle(sup.up, v) for k, v in refs.items()}, "seconds": sec,
            "floor_median_above": float(np.median(above)), "floor_p95_abs": float(np.percentile(np.abs(above), 95)),
            "lost": float(np.mean(floor[objects])), "lost_standing": float(np.mean(floor[standing])),
            "lost_walls": float(np.mean(walls[objects])), "floor_left": float(np.mean(~(floor | walls)[label == SCANNET_FLOOR])),
            "per_object": per, "band_median": float(np.median(sup.floor_surface.band)) if sup.floor_surface else None}
        masks[name] = (floor, walls, pg)
    if image:
        rows = []
        for name in CONFIGS:
            floor, walls, pg = masks[name]
            col = np.full((len(pts), 3), 0.82)  # removed floor (and wall) points that are no object
            col[~(floor | walls) & ~objects] = (0.50, 0.50, 0.50)  # kept, no object (unlabelled, residue)
            col[~(floor | walls) & objects] = (0.20, 0.45, 0.85)  # kept object points: blue
            col[walls & objects] = (0.98, 0.80, 0.55)  # object points the wall removal takes: pale orange
            col[floor & objects] = (0.90, 0.10, 0.05)  # object points the floor removal takes: red
            sel = np.flatnonzero(pg[:, 2] < 0.6)
            idx = sel[np.argsort((floor & objects)[sel], kind="stable")]  # red drawn last
            rows.append(splat(pg[idx], np.zeros(len(idx), np.int64), (1400, 150), azim_deg=-90.0, elev_deg=0.0,
                              colors=col[idx]))
        _png(IMAGES / "floor_scannet_side.png", np.concatenate(rows, axis=0))
    return out


# ------------------------------------------------------------------------------------------ SUN RGB-D


def bench_sunrgbd(folder: Path) -> dict:
    view = read_sunrgbd_view(folder)
    boxes = view.boxes
    cloud = denoise(view.cloud, DENOISE).cloud
    pts = cloud.points
    inside = np.zeros(len(pts), bool)
    for b in boxes:
        inside |= b.contains(pts, 0.10)
    z0 = float(np.percentile(pts[:, 2], 1))
    ref_n, ref_d, sigma = trimmed_plane(pts[(pts[:, 2] < z0 + 0.15) & ~inside])
    ref_n, ref_d = (ref_n, ref_d) if ref_n[2] > 0 else (-ref_n, -ref_d)
    objects = np.zeros(len(pts), bool)
    for b in boxes:
        objects |= b.contains(pts)
    objects &= pts @ ref_n - ref_d > max(3 * sigma, 0.01)
    out = {"n_points": len(pts), "n_object_points": int(objects.sum()), "ref_from_z": angle(ref_n, [0, 0, 1]),
           "ref_sigma": sigma, "runs": {}}
    for name, over in CONFIGS.items():
        sup, floor, walls, sec = removal(cloud, over)
        out["runs"][name] = {"tilt": {"+Z (dataset gravity)": angle(sup.up, [0, 0, 1]), "plane on the floor": angle(sup.up, ref_n)},
                             "lost": float(np.mean(floor[objects])), "lost_walls": float(np.mean(walls[objects])),
                             "kind": sup.support_kind, "seconds": sec}
    return out


# ------------------------------------------------------------------------------------------------ PCL


def bench_pcl(folder: Path) -> list:
    rows = []
    for path in sorted(folder.glob("*.pcd")):
        cloud = denoise(read_points(path), DENOISE).cloud
        pts = cloud.points
        row = {"scan": path.stem, "n_points": len(pts), "runs": {}}
        if path.stem in PCL_SUPPORT:
            pix = cloud.attributes["pixel"]
            n, d, sigma = trimmed_plane(pts[_pixel_mask(pix, PCL_SUPPORT[path.stem])])
            n, d = (n, d) if d < 0 else (-n, -d)  # the sensor (origin) above the support
            h = pts @ n - d
            objects = np.zeros(len(pts), bool)
            for r0, r1, c0, c1 in PCL_OBJECTS[path.stem]:
                # the support right under the object (a strip below its box): depth sensors bend
                # far planes by a cm or more, so the plane from elsewhere is not the local level
                strip = _pixel_mask(pix, [(r1, r1 + 20, c0, c1)]) & (np.abs(h) < 0.05)
                level, s_loc = (float(np.median(h[strip])), 1.4826 * float(np.median(np.abs(h[strip] - np.median(h[strip]))))) \
                    if strip.sum() >= 20 else (0.0, sigma)
                cand = np.flatnonzero(_pixel_mask(pix, [(r0, r1, c0, c1)]) & (h - level > max(3 * s_loc, 0.01)))
                objects[cand[_largest_component(pts[cand], 0.02)]] = True
            row.update(ref_sigma=sigma, ref=n)
        else:  # one segmented object, no support
            objects = np.ones(len(pts), bool)
            row.update(ref_sigma=None, ref=None)
        row["n_object_points"] = int(objects.sum())
        for name, over in CONFIGS.items():
            sup, floor, walls, sec = removal(cloud, {"distance_threshold": 0.02, **over})
            row["runs"][name] = {"tilt": None if row["ref"] is None or sup.floor_plane is None else angle(sup.up, row["ref"]),
                                 "kind": sup.support_kind, "lost": float(np.mean(floor[objects])),
                                 "lost_walls": float(np.mean(walls[objects])), "seconds": sec}
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------- generated rooms


def bench_generated(n_rooms: int) -> dict:
    from scan2cad_jrd.synth.floor_rooms import OBJECT_NAMES, FloorRoomConfig, floor_room
    from scan2cad_jrd.synth.scanner import ScannerConfig
    from scan2cad_jrd.synth.scenes import SceneConfig, compose_scene, scan_scene

    acc = {k: {name: [] for name in CONFIGS} for k in ("tilt", "lost", "left", "n_obj", "n_floor")}
    for i in range(n_rooms):
        scene = compose_scene(SceneConfig(clutter_probability=0.0), seed=3000 + i)
        ss = scan_scene(scene, n_views=3, config=ScannerConfig(width=320, height=240), seed=3000 + i)
        cloud = denoise(ss.scan.to_point_cloud(), DENOISE).cloud
        inst = cloud.attributes["instance"]
        floor_truth = (inst < 0) & (np.abs(cloud.points[:, 2]) < 0.05)
        for name, over in CONFIGS.items():
            sup, floor, walls, _ = removal(cloud, {"up_hint": "+z", **over})
            acc["tilt"][name].append(angle(sup.up, [0, 0, 1]))
            acc["lost"][name].append(int(np.sum(floor[inst >= 0])))
            acc["left"][name].append(int(np.sum(~(floor | walls)[floor_truth])))
            acc["n_obj"][name].append(int(np.sum(inst >= 0)))
            acc["n_floor"][name].append(int(floor_truth.sum()))
    thick = {}
    for th in (0.03, 0.05):
        for seed in (1, 2, 3):
            room = floor_room(seed, FloorRoomConfig(thickness=th))
            inst = room.cloud.attributes["instance"]
            for name, over in CONFIGS.items():
                sup, floor, walls, _ = removal(room.cloud, {"up_hint": "+z", **over})
                r = thick.setdefault((th, name), {"tilt": [], "lost": [], "left": [], "per": []})
                r["tilt"].append(angle(sup.up, room.reference_normal()))
                r["lost"].append(float(np.mean(floor[inst >= 0])))
                r["left"].append(float(np.mean(~(floor | walls)[inst < 0])))
                r["per"].append([float(np.mean(floor[inst == k])) for k in range(len(OBJECT_NAMES))])
    return {"rooms": acc, "n_rooms": n_rooms, "thick": thick, "names": OBJECT_NAMES}


# -------------------------------------------------------------------------------------------- report


def report(args, scannet, sun, pcl, gen, wall: float) -> str:
    L = header("Floor benchmark: tilt and object points lost to floor removal, before / after", script=__file__,
               preset="before: `SupportConfig(robust_floor=False, keep_columns=False)`; after: the robust floor with the "
                      "column rule, `SupportConfig(keep_columns=True)` (the defaults)",
               libraries=("open3d", "numpy"), notes=[f"wall time: {wall:.0f} s in all"])
    L += ["Before: the flat RANSAC floor with its noise band (`SupportConfig(robust_floor=False, keep_columns=False)`, "
         "which reproduces the previous code exactly). After: the robust floor with the column rule (`frontend/floor.py`: per-cell floor "
         "levels, robust plane, warped height map, thickness-adaptive band, columns). Every scan denoised with "
         "`DenoiseConfig(voxel_size=0.01)`; PCL scans with a 2 cm threshold as in the front-end benchmark. "
         "\"Lost to floor removal\" counts object points the floor removal drops; points the wall removal drops "
         "are counted apart. How each reference was checked: see the script's docstring.", ""]
    if scannet:
        s, b, a = scannet, scannet["runs"]["before"], scannet["runs"]["after"]
        L += [f"## ScanNet scene0000_00 ({s['n_points']} vertices after denoising, {s['n_floor']} labelled floor, "
              f"{s['n_objects']} annotated objects with {s['n_object_points']} vertices)", "",
              "| measure | before | after |", "|---|---:|---:|"]
        for k in s["refs_from_z"]:
            L.append(f"| floor tilt vs plane {k} (deg; that plane is {s['refs_from_z'][k]:.2f} deg from +Z) | "
                     f"{b['tilt'][k]:.2f} | {a['tilt'][k]:.2f} |")
        L += [f"| labelled floor above the removal surface: median (cm) | {100 * b['floor_median_above']:.1f} | "
              f"{100 * a['floor_median_above']:.1f} |",
              f"| labelled floor off the removal surface: 95th percentile of abs (cm) | {100 * b['floor_p95_abs']:.1f} | "
              f"{100 * a['floor_p95_abs']:.1f} |",
              f"| median floor band (cm) | {100 * b['band_median']:.1f} | {100 * a['band_median']:.1f} |",
              f"| **object points lost to floor removal, all objects** | {_pct(b['lost'])} | **{_pct(a['lost'])}** |",
              f"| object points lost to floor removal, without the objects lying flat on the floor | "
              f"{_pct(b['lost_standing'])} | {_pct(a['lost_standing'])} |",
              f"| object points lost to wall removal (not this benchmark's subject) | {_pct(b['lost_walls'])} | "
              f"{_pct(a['lost_walls'])} |",
              f"| labelled floor points left after floor and wall removal | {_pct(b['floor_left'])} | "
              f"{_pct(a['floor_left'])} |",
              f"| support detection + removal time (s) | {b['seconds']:.1f} | {a['seconds']:.1f} |", "",
              "Objects lying flat on the floor (most points within 10 cm of it): " + ", ".join(s["flat"]) + ".", "",
              "Per object reaching down to the floor, share of its points lost to floor removal:", "",
              "| object | before | after |", "|---|---:|---:|"]
        for k in b["per_object"]:
            L.append(f"| {k} | {_pct(b['per_object'][k])} | {_pct(a['per_object'].get(k, float('nan')))} |")
        L += ["", "![ScanNet side view](../../docs/images/floor_scannet_side.png)", "",
              "`docs/images/floor_scannet_side.png`: the room's lowest 60 cm seen from the side (gravity frame), "
              "before (top) and after (bottom): blue kept object points, red object points the floor removal "
              "takes, pale orange object points the wall removal takes, dark grey other kept points, light grey "
              "removed floor and walls.", ""]
    if sun:
        b, a = sun["runs"]["before"], sun["runs"]["after"]
        L += [f"## SUN RGB-D 000017 ({sun['n_points']} points after denoising, {sun['n_object_points']} object points "
              f"in the 2 boxes; reference floor plane {sun['ref_from_z']:.2f} deg from +Z, sigma "
              f"{100 * sun['ref_sigma']:.1f} cm)", "", "| measure | before | after |", "|---|---:|---:|"]
        for k in b["tilt"]:
            L.append(f"| floor tilt vs {k} (deg) | {b['tilt'][k]:.2f} | {a['tilt'][k]:.2f} |")
        L += [f"| **object points lost to floor removal** | {_pct(b['lost'])} | **{_pct(a['lost'])}** |",
              f"| object points lost to wall removal | {_pct(b['lost_walls'])} | {_pct(a['lost_walls'])} |", ""]
    if pcl:
        L += ["## PCL depth clouds (camera frame)", "",
              "| scan | points | object points | support | tilt vs hand-picked plane (deg), before / after | "
              "object points lost to floor removal, before / after | lost to walls, before / after |",
              "|---|---:|---:|---|---|---|---|"]
        for r in pcl:
            b, a = r["runs"]["before"], r["runs"]["after"]
            tilt = "n/a (no support in the scan)" if r["ref"] is None else f"{b['tilt']:.2f} / {a['tilt']:.2f}"
            L.append(f"| {r['scan']} | {r['n_points']} | {r['n_object_points']} | {b['kind']} / {a['kind']} | {tilt} | "
                     f"{_pct(b['lost'])} / **{_pct(a['lost'])}** | {_pct(b['lost_walls'])} / {_pct(a['lost_walls'])} |")
        L.append("")
    if gen:
        r = gen["rooms"]
        L += ["## Generated rooms", "",
              f"{gen['n_rooms']} `synth.scenes` rooms (3 views 320x240 with the sensor noise model, world frame, up hint "
              "\"+z\", no clutter):", "", "| measure | before | after |", "|---|---:|---:|",
              f"| floor normal error (deg): median / max | {np.median(r['tilt']['before']):.3f} / "
              f"{np.max(r['tilt']['before']):.3f} | {np.median(r['tilt']['after']):.3f} / {np.max(r['tilt']['after']):.3f} |",
              f"| object points lost to floor removal | {_pct(sum(r['lost']['before']) / sum(r['n_obj']['before']))} | "
              f"{_pct(sum(r['lost']['after']) / sum(r['n_obj']['after']))} |",
              f"| floor points (within 5 cm of z = 0) left after removal | "
              f"{_pct(sum(r['left']['before']) / sum(r['n_floor']['before']))} | "
              f"{_pct(sum(r['left']['after']) / sum(r['n_floor']['after']))} |", "",
              "`synth.floor_rooms` (reconstructed-style floor: thick slab, tilted 1 deg, bent 1 deg, 1 cm sag; 3 seeds each):",
              "", "| floor | run | tilt error (deg), max | objects lost, mean | " + " | ".join(gen["names"]) +
              " | floor left |", "|---|---|---:|---:|" + "---:|" * len(gen["names"]) + "---:|"]
        for (th, name), v in sorted(gen["thick"].items(), key=lambda kv: (kv[0][0], kv[0][1] != "before")):
            per = np.mean(np.array(v["per"]), axis=0)
            L.append(f"| {100 * th:.0f} cm | {name} | {max(v['tilt']):.2f} | {_pct(np.mean(v['lost']))} | "
                     + " | ".join(_pct(p) for p in per) + f" | {_pct(np.mean(v['left']))} |")
        L.append("")
    return "\n".join(L) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=12, help="synth.scenes rooms")
    ap.add_argument("--no-image", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    scans = shared_root() / "data" / "scans"
    scannet = sun = None
    pcl = []
    if (scans / "scannet_scene0000_00").is_dir():
        print("ScanNet ...", flush=True)
        scannet = bench_scannet(scans / "scannet_scene0000_00", not args.no_image)
    if (scans / "sunrgbd_000017").is_dir():
        print("SUN RGB-D ...", flush=True)
        sun = bench_sunrgbd(scans / "sunrgbd_000017")
    if (scans / "pcl").is_dir():
        print("PCL ...", flush=True)
        pcl = bench_pcl(scans / "pcl")
    if not (scannet or sun or pcl):
        print(f"  real scans not found under {scans}: skipped", flush=True)
    print("generated rooms ...", flush=True)
    gen = bench_generated(args.rooms) if args.rooms else None
    text = report(args, scannet, sun, pcl, gen, time.perf_counter() - t0)
    write_text_atomic(RESULTS, text)
    print(text)


if __name__ == "__main__":
    main()
