"""Real scans with labels through the default pipeline: the ScanNet room scene0000_00 and the SUN
RGB-D view 000017, scored against their annotations. Writes benchmarks/results/real_rooms.md
(atomically) and docs/images/real_rooms_scannet.png (a contact sheet: per furniture object the scan
crop beside the exported mesh).

    OMP_NUM_THREADS=1 python benchmarks/bench_real_rooms.py [--model M --db DB] [--work DIR] [--no-image]

What runs: ``run_batch`` (what ``scan2cad run`` calls) with the built-in pipeline for scans
(``scan_to_cad``), the bundled model and the default database, serially in this process, on
``scene0000_00_vh_clean_2.ply`` as it is, and on the SUN RGB-D view written to a PLY (its
``.bin`` is no scan format the reader takes). Nothing of the annotation reaches the pipeline.

How it is scored (the intermediates under ``OUT/<item>/work/`` are kept subsets of the input points,
so every point the front end kept or removed is an input vertex, found again by exact position):

* **ScanNet truth**: the annotated instances (``aggregation.json`` through ``segs.json``); the
  furniture are those whose ScanNet name :data:`CATEGORY_MAP` maps to one of our 9 categories.
* **Instance IoU**: an exported object is the set of input vertices in its ``points`` file (the
  segment stage's object); its IoU with an annotated instance is counted over the input vertices
  (:mod:`scan2cad_jrd.export.instance_accuracy`). Exported objects and annotated instances (all of
  them, walls and clutter too, so that an exported wall piece is told apart from a missed chair)
  are matched one to one greedily by IoU, at IoU >= 0.5. Recall: the share of furniture matched;
  precision: the share of exported objects matched to furniture. This primary figure follows the
  official ScanNet convention (IoU over all vertices, unannotated ones included); a secondary line
  (:func:`match_annotated`) leaves the unannotated vertices (label -1) out of both sides.
* **Category right**: the category the result reports (``"unknown"`` for "no good match" counts
  as wrong) equals the mapped category; the retrieved source's category is listed next to it.
* **Points lost**: of each object's vertices, the share the denoise stage drops; of those it keeps,
  the share the support stage removes as floor and as walls/ceiling (the stage's own removal,
  recomputed from its config and checked point for point against its kept cloud, then split:
  "walls" is the removal without the floor plane, "floor" the rest, as in ``bench_floor.py``), and
  the share the support stage kept but no exported object holds (left out by the segmentation or
  dropped later).
* **scan -> mesh**: median distance (cm) from the annotated object's vertices to its matched
  exported mesh (brought back to the input frame), and from the exported object's own points.
* **Segmentation alone**: the segment step rerun on the support stage's cloud with other DBSCAN
  radii (DBSCAN alone), with the oversize mesh fallback and with the mesh segmentation (no model):
  how many furniture objects each gets as one instance (IoU >= 0.5).
* **SUN RGB-D truth**: per labelled box, the view's points inside it more than 3 cm above its
  bottom (the boxes stand on the floor; a point in two boxes goes to the smaller): point IoU, as
  above, not a 3D box IoU.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
from PIL import Image, ImageDraw
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.export.instance_accuracy import InstanceMatching, match_instances  # noqa: E402
from scan2cad_jrd.frontend.process import ScanMesh, SegmentStepConfig, in_metres, segment_step, support_step  # noqa: E402
from scan2cad_jrd.frontend.support import support_mask  # noqa: E402
from scan2cad_jrd.geometry.surface import point_mesh_distance  # noqa: E402
from scan2cad_jrd.io.meshes import read_mesh  # noqa: E402
from scan2cad_jrd.io.points import write_points  # noqa: E402
from scan2cad_jrd.io.scannet import read_scannet_scene  # noqa: E402
from scan2cad_jrd.io.sunrgbd import read_sunrgbd_view  # noqa: E402
from scan2cad_jrd.paths import shared_root  # noqa: E402
from scan2cad_jrd.pipeline.artifacts import read_cloud  # noqa: E402
from scan2cad_jrd.pipeline.config import default_pipeline_name, load_pipeline  # noqa: E402
from scan2cad_jrd.pipeline.executors import SerialExecutor  # noqa: E402
from scan2cad_jrd.pipeline.registry import default_registry  # noqa: E402
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch  # noqa: E402
from scan2cad_jrd.pipeline.stages.frontend import read_frame  # noqa: E402
from scan2cad_jrd.viz.contact_sheet import tile_sheet  # noqa: E402
from scan2cad_jrd.viz.render import RenderConfig, camera_for_box, render_mesh_parts  # noqa: E402

from provenance import header, publish  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "real_rooms.md"
IMAGE = ROOT / "docs" / "images" / "real_rooms_scannet.png"
IOU = 0.5
GOALS = {"recall": 0.90, "category": 0.80, "lost": 0.02}

#: ScanNet object names (aggregation labels, raw category names) -> our 9 categories. Names not
#: listed are not furniture here (walls, windows, curtains, counters, the toilet, the refrigerator,
#: the sink, small objects).
CATEGORY_MAP: Dict[str, str] = {
    "chair": "chair", "office chair": "chair", "armchair": "chair", "sofa chair": "chair", "stool": "chair",
    "table": "table", "coffee table": "table", "end table": "table", "dining table": "table",
    "kitchen table": "table", "round table": "table", "side table": "table",
    "desk": "desk",
    "cabinet": "cabinet", "cabinets": "cabinet", "kitchen cabinet": "cabinet", "kitchen cabinets": "cabinet",
    "nightstand": "cabinet", "dresser": "cabinet", "file cabinet": "cabinet", "wardrobe": "cabinet",
    "couch": "sofa", "sofa": "sofa", "loveseat": "sofa",
    "bed": "bed",
    "bookshelf": "shelf", "bookcase": "shelf", "shelf": "shelf", "shelves": "shelf",
    "trashcan": "bin", "trash can": "bin", "recycling bin": "bin", "wastebasket": "bin",
    "tv": "display", "monitor": "display", "computer monitor": "display",
}
#: The objects issue 14 names (beds, couch, tables, desk, stools, cabinets, nightstands, chairs).
ISSUE_NAMES = frozenset({"bed", "couch", "sofa", "table", "desk", "stool", "cabinet", "nightstand", "chair",
                         "office chair", "armchair"})
#: mmdet3d's SUN RGB-D classes -> ours (toilet and bathtub have none).
SUN_MAP = {"bed": "bed", "table": "table", "sofa": "sofa", "chair": "chair", "desk": "desk", "dresser": "cabinet",
           "night_stand": "cabinet", "bookshelf": "shelf"}
#: DBSCAN radii of the segmentation-alone sweep (None: the default, adaptive radius).
SWEEP = (None, 0.07, 0.05, 0.035)
#: What was seen by looking at the contact sheet, with the run it was seen for (exported objects,
#: matched furniture); printed only while a run gives the same counts (else: look again).
LOOKED_AT = {
    "counts": [41, 4],
    "text": (
        'What the picture shows (looked at on 2026-12-17, for a run with these counts; the wall rule as the floor\'s, the remnant rules and the recalibrated confidence on): every right-hand panel holds an exported mesh, and now some say "ok" with a wrong category instead of "no good match". The four matches: the bar stool #28 (round seat, thin broken legs in the scan) as a tall open square bin, reported "bin"; the low table #34 as a low slatted bench-like frame ("unknown", a chair source); the bed #37 (dark blue cover) as a boxy armchair ("unknown", a sofa source); the tall flat cabinet #38 as a tall closed box, reported "shelf". Among the misses the desk #7 now overlaps a desk with a drawer pedestal (IoU 0.42, the right kind, not enough overlap); the rest are pieces holding several objects or part of one: trashcans #12 and #13 both overlap one tall bookshelf, trashcan #14 and the tv #15 chests of drawers, the small table #35 a wide bookshelf, the couch #32 (L-shaped, IoU 0.49) a low coffee table, the other stools a round bin, a rounded cabinet and a tall cabinet on legs, the cabinets #39-#43 shelves and lidded chests, the nightstands bookshelves. The scan crops themselves are partial (ScanNet leaves stool legs and cabinet sides unannotated or unseen), and small objects come out as tall shelves: the retrieval does not hold the object\'s proportions on these real crops.'
    ),
}


# -------------------------------------------------------------------------------------------- running


def run_pipeline(inputs: List[Path], out: Path, resources, resume: bool = False) -> dict:
    """The default pipeline on ``inputs`` into ``out`` (serial, this process): status and times.
    resume : keep what an earlier run left in ``out`` (its finished stages are reused, so the times
    are not measured)."""
    if not resume:
        shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_batch(inputs, out, executor=SerialExecutor(),
                    options=RunOptions(progress=False, resources=resources, write_index=True))
    wall = time.perf_counter() - t0
    (st,) = res.statuses
    return {"item_dir": out / st.item, "ok": st.ok, "wall_s": wall, "item_s": st.seconds,
            "stages": {s.name: s.seconds for s in st.stages if s.state == "done"},
            "error": None if st.ok else f"{st.error['stage']}: {st.error['message'][:200]}"}


def _stage_dirs(item_dir: Path) -> Tuple[Dict[str, Path], Dict[str, Any]]:
    """The stage folders of an item of the default scan pipeline and the stages' configs."""
    pipe = load_pipeline(default_pipeline_name("scan"), default_registry())
    return {s.name: item_dir / "work" / s.dir_name for s in pipe.stages}, {s.name: s.config for s in pipe.stages}


def _index_of(tree: cKDTree, points: np.ndarray, what: str) -> np.ndarray:
    """(K,) indices of ``points`` among the input points of ``tree`` (exact positions)."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    dist, idx = tree.query(points, k=1)
    if dist.max() > 1e-6:
        raise RuntimeError(f"{what}: {int(np.sum(dist > 1e-6))} points are not input points (max {dist.max():.3g})")
    return idx.astype(np.int64)


def match_annotated(pred: np.ndarray, truth: np.ndarray) -> Tuple[InstanceMatching, int]:
    """The secondary convention: the matching with the unannotated vertices (truth -1) left out of
    both sides (neither in a prediction's size nor in the truth), and the number of predictions
    (those lying wholly on unannotated vertices still count, as unmatched, in the precision)."""
    n_pred = len(np.unique(pred[pred >= 0]))
    return match_instances(np.where(truth >= 0, pred, -1), truth, IOU), n_pred


def analyse(item_dir: Path, points: np.ndarray, truth: np.ndarray) -> dict:
    """Everything the scoring needs from one finished item whose input points are ``points`` (N, 3):
    per input point the exported object (pred, -1 none) and the front end's masks; the matching
    against ``truth`` (N,) instance labels; the exported objects' records and meshes (input frame)."""
    dirs, configs = _stage_dirs(item_dir)
    tree = cKDTree(points)
    n = len(points)
    den = read_cloud(dirs["denoise"] / "cloud.npz")
    den_idx = _index_of(tree, den.points, "denoise cloud")
    kept_den = np.zeros(n, bool)
    kept_den[den_idx] = True
    sup_cloud = read_cloud(dirs["support"] / "cloud.npz")
    sup_idx = _index_of(tree, sup_cloud.points, "support cloud")
    kept_sup = np.zeros(n, bool)
    kept_sup[sup_idx] = True
    # the support stage's removal, recomputed and split into floor and walls
    cfg = configs["support"]
    frame = read_frame(dirs["denoise"] / "frame.json")
    step = support_step(den, frame, cfg)
    metric = in_metres(den, frame).points
    margin = cfg.margin or None
    removed = support_mask(metric, step.support, margin)
    walls = support_mask(metric, replace(step.support, floor_plane=None), margin)
    floor_all, walls_all = np.zeros(n, bool), np.zeros(n, bool)
    floor_all[den_idx] = removed & ~walls
    walls_all[den_idx] = walls
    mismatch = int(np.sum(kept_sup[den_idx] != ~removed))
    result = json.loads((item_dir / "result.json").read_text(encoding="utf-8"))
    input_from_export = np.linalg.inv(np.asarray(result.get("export_from_input", np.eye(4)), np.float64))
    pred = np.full(n, -1, np.int64)
    objects = []
    for k, obj in enumerate(result["objects"]):
        idx = _index_of(tree, read_cloud(item_dir / obj["files"]["points"]).points, f"object {k}")
        pred[idx] = k
        v, f = read_mesh(item_dir / obj["files"]["ply"])
        v = v @ input_from_export[:3, :3].T + input_from_export[:3, 3]
        own = float(np.median(point_mesh_distance(points[idx], v, f, n_threads=1))) if len(idx) else float("nan")
        objects.append({"k": k, "category": obj.get("category"), "source_category": obj.get("source_category"),
                        "source_id": obj.get("source_id"), "match": obj.get("match"),
                        "confidence": obj.get("confidence"), "n_points": len(idx), "mesh": (v, f), "own_cm": 100 * own})
    return {"pred": pred, "kept_den": kept_den, "kept_sup": kept_sup, "floor": floor_all, "walls": walls_all,
            "support_mismatch": mismatch, "objects": objects, "matching": match_instances(pred, truth, IOU),
            "support_cloud": sup_cloud, "support_index": sup_idx, "support_frame": step.frame, "segment_config": configs["segment"],
            "support_summary": {"kind": step.support.support_kind, "n_walls": len(step.support.wall_planes)}}


def object_rows(a: dict, points: np.ndarray, truth: np.ndarray, ids: List[int], names: Dict[int, str],
                categories: Dict[int, Optional[str]]) -> List[dict]:
    """Per annotated object ``ids``: its losses, its match and the match's category and distances."""
    m: InstanceMatching = a["matching"]
    pred_of = m.pred_of
    rows = []
    for g in ids:
        sel = truth == g
        den = sel & a["kept_den"]
        sup = sel & a["kept_sup"]
        k = pred_of.get(g)
        row = {"id": g, "name": names[g], "category": categories[g], "n": int(sel.sum()),
               "lost_denoise": float(np.mean(~a["kept_den"][sel])),
               "lost_floor": float(np.mean(a["floor"][den])) if den.any() else float("nan"),
               "lost_walls": float(np.mean(a["walls"][den])) if den.any() else float("nan"),
               "left_out": float(np.mean(a["pred"][sup] < 0)) if sup.any() else float("nan"),
               "best_iou": m.best_iou(g), "matched": k}
        # the exported object overlapping it most (matched or not)
        col = np.flatnonzero(m.truth_ids == g)
        if len(col) and len(m.pred_ids) and m.iou[:, col[0]].max() > 0:
            row["best_pred"] = int(m.pred_ids[int(np.argmax(m.iou[:, col[0]]))])
        else:
            row["best_pred"] = None
        if k is not None:
            o = a["objects"][k]
            v, f = o["mesh"]
            row.update(reported=o["category"], source_category=o["source_category"], source_id=o["source_id"],
                       gt_cm=100 * float(np.median(point_mesh_distance(points[sel], v, f, n_threads=1))),
                       own_cm=o["own_cm"])
        rows.append(row)
    return rows


def segmentation_sweep(a: dict, truth: np.ndarray, furniture: List[int], mesh: Optional[ScanMesh] = None) -> List[dict]:
    """The segment step alone on the support stage's cloud: DBSCAN alone (``oversize_mesh_fallback``
    off) at other radii, and, when ``mesh`` (the scan's triangles over the input points) is given,
    DBSCAN with the oversize mesh fallback (``eps`` "fallback") and the mesh segmentation alone
    (``eps`` "mesh"): instances and furniture with an instance at IoU >= 0.5 (no filter after it,
    no model)."""
    base: SegmentStepConfig = a["segment_config"]
    idx_sup = a["support_index"]
    if mesh is not None:
        mesh = mesh._replace(index=idx_sup)
    out = []
    for eps in SWEEP + (("fallback", "mesh") if mesh is not None else ()):
        if eps == "mesh":
            cfg = replace(base, mesh_segmentation=True)
        elif eps == "fallback":
            cfg = replace(base, mesh_segmentation=False, oversize_mesh_fallback=True)
        else:
            cfg = replace(base, mesh_segmentation=False, oversize_mesh_fallback=False,
                          cluster=base.cluster if eps is None else replace(base.cluster, eps=eps, adaptive_eps_factor=0.0))
        step = segment_step(a["support_cloud"], a["support_frame"], cfg, mesh)
        pred = np.full(len(truth), -1, np.int64)
        for i, inst in enumerate(step.instances):
            pred[idx_sup[inst]] = i
        m = match_instances(pred, truth, IOU)
        m_ann, _ = match_annotated(pred, truth)
        dropped = len(step.result.oversized)
        out.append({"eps": eps, "n": len(step.instances), "found": sum(g in m.pred_of for g in furniture),
                    "found_annotated": sum(g in m_ann.pred_of for g in furniture),
                    "dropped_large": dropped, "method": step.method, "median_best_iou": float(np.median([m.best_iou(g) for g in furniture]))})
    return out


# -------------------------------------------------------------------------------------------- ScanNet


def bench_scannet(folder: Path, work: Path, resources, image: bool, resume: bool = False) -> dict:
    scene = read_scannet_scene(folder)
    ply = folder / f"{Path(scene.cloud.source_file).name[:-len('.labels.ply')]}.ply"
    points, truth = scene.cloud.points, scene.cloud.attributes["instance"]
    run = run_pipeline([ply], work / "scannet", resources, resume)
    if not run["ok"]:
        return {"run": run}
    names = scene.instance_labels
    cats = {g: CATEGORY_MAP.get(n) for g, n in names.items()}
    furniture = sorted(g for g, c in cats.items() if c is not None)
    issue = [g for g in furniture if names[g] in ISSUE_NAMES]
    a = analyse(run["item_dir"], points, truth)
    rows = object_rows(a, points, truth, furniture, names, cats)
    m = a["matching"]
    m_ann, n_pred = match_annotated(a["pred"], truth)
    truth_of = m.truth_of
    exported = []
    for o in a["objects"]:
        row = {k: v for k, v in o.items() if k != "mesh"}
        g = truth_of.get(o["k"])
        r = np.flatnonzero(m.pred_ids == o["k"])
        best = int(m.truth_ids[int(np.argmax(m.iou[r[0]]))]) if len(r) and len(m.truth_ids) else None
        row.update(matched=None if g is None else f"{names[g]} #{g}",
                   best=None if best is None else f"{names[best]} #{best} (IoU {m.iou[r[0]].max():.2f})")
        exported.append(row)
    out = {"run": run, "rows": rows, "exported": exported,
           "n_exported_furniture": sum(1 for g in truth_of.values() if cats.get(g)), "furniture": furniture, "issue": issue,
           "recall": m.recall(furniture), "recall_issue": m.recall(issue), "precision": m.precision(furniture),
           "annotated": {"found": sum(g in m_ann.pred_of for g in furniture), "n_pred": n_pred,
                         "matched_furniture": sum(1 for g in m_ann.truth_of.values() if cats.get(g))},
           "support_mismatch": a["support_mismatch"], "support": a["support_summary"],
           "sweep": segmentation_sweep(a, truth, furniture, ScanMesh(points, scene.faces, scene.cloud.colors,
                                                                     np.zeros(0, np.int64))),
           "n_points": len(points)}
    matched = [r for r in rows if r["matched"] is not None]
    out["category"] = float(np.mean([r["reported"] == r["category"] for r in matched])) if matched else float("nan")
    out["source_category"] = float(np.mean([r["source_category"] == r["category"] for r in matched])) if matched \
        else float("nan")
    if image:
        contact_sheet_png(scene, rows, a, IMAGE)
    return out


# ------------------------------------------------------------------------------------------ SUN RGB-D


def sun_truth(view) -> np.ndarray:
    """(N,) box index per point of the view (-1 none): inside the box, more than 3 cm above its
    bottom; a point in two boxes goes to the smaller box."""
    pts = view.cloud.points
    truth = np.full(len(pts), -1, np.int64)
    for i in np.argsort([-np.prod(b.size) for b in view.boxes]):  # largest first, smaller overwrite
        b = view.boxes[i]
        inside = b.contains(pts) & (pts[:, 2] > b.centre[2] - b.size[2] / 2 + 0.03)
        truth[inside] = i
    return truth


def bench_sunrgbd(folder: Path, work: Path, resources, resume: bool = False) -> dict:
    view = read_sunrgbd_view(folder)
    ply = write_points(work / "sunrgbd_input" / f"{Path(view.cloud.source_file).stem}.ply", view.cloud)
    run = run_pipeline([ply], work / "sunrgbd", resources, resume)
    if not run["ok"]:
        return {"run": run}
    truth = sun_truth(view)
    a = analyse(run["item_dir"], view.cloud.points, truth)
    names = {i: b.category for i, b in enumerate(view.boxes)}
    cats = {i: SUN_MAP.get(b.category) for i, b in enumerate(view.boxes)}
    rows = object_rows(a, view.cloud.points, truth, list(names), names, cats)
    exported = [{k: v for k, v in o.items() if k != "mesh"} for o in a["objects"]]
    return {"run": run, "rows": rows, "exported": exported, "matching": a["matching"],
            "precision": a["matching"].precision(list(names)), "support_mismatch": a["support_mismatch"]}


# ------------------------------------------------------------------------------------------ the picture


def _crop_meshes(scene, sel: np.ndarray, levels: int = 8):
    """The scan crop of vertices ``sel`` (N,) bool: the scene's triangles with all corners in it,
    one mesh per quantised colour (the renderer colours per mesh)."""
    f = scene.faces[np.all(sel[scene.faces], axis=1)]
    if len(f) == 0:
        return []
    col = scene.cloud.colors[f].mean(axis=1)
    q = np.minimum((col * levels).astype(np.int64), levels - 1)
    key = q[:, 0] * levels * levels + q[:, 1] * levels + q[:, 2]
    meshes = []
    for k in np.unique(key):
        rgb = (np.array([k // (levels * levels), (k // levels) % levels, k % levels]) + 0.5) / levels
        meshes.append((scene.cloud.points, f[key == k], tuple(np.clip(rgb, 0, 1).tolist())))
    return meshes


def _note(img: np.ndarray, text: str) -> np.ndarray:
    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((8, img.shape[0] // 2 - 6), text, fill=(150, 30, 30))
    return np.asarray(im)


def contact_sheet_png(scene, rows: List[dict], a: dict, path: Path, size: int = 200) -> Path:
    """Per furniture object: the scan crop (left) beside the exported mesh it matched or, when it
    matched none, of the exported object overlapping it most (right), one camera for both, looking
    from the room's centre side (the side the scanner saw)."""
    pts = scene.cloud.points
    room_centre = (pts.min(0) + pts.max(0)) / 2
    rc = RenderConfig(supersample=2, n_threads=1)
    tiles, labels = [], []
    for r in rows:
        sel = scene.cloud.attributes["instance"] == r["id"]
        k = r["matched"] if r["matched"] is not None else r["best_pred"]
        mesh = a["objects"][k]["mesh"] if k is not None else None
        lo, hi = pts[sel].min(0), pts[sel].max(0)
        if mesh is not None:
            lo, hi = np.minimum(lo, mesh[0].min(0)), np.maximum(hi, mesh[0].max(0))
        d = room_centre[:2] - (lo[:2] + hi[:2]) / 2
        d = d / (np.linalg.norm(d) or 1.0)
        cam = camera_for_box(lo, hi, direction=(float(d[0]), float(d[1]), 0.7))
        left = render_mesh_parts(_crop_meshes(scene, sel), size, size, cam, rc)
        if mesh is None:
            right = _note(np.full((size, size, 3), 255, np.uint8), "no exported object here")
        else:
            right = render_mesh_parts([(mesh[0], mesh[1], (0.55, 0.65, 0.85))], size, size, cam, rc)
            if r["matched"] is None:
                right = _note(right, f"not matched (IoU {r['best_iou']:.2f})")
        tiles.append(np.concatenate([left, np.full((size, 2, 3), 200, np.uint8), right], axis=1))
        got = (f"-> {r['reported']} ({r['source_category']}), IoU {r['best_iou']:.2f}" if r["matched"] is not None
               else f"missed, best IoU {r['best_iou']:.2f}")
        labels.append(f"{r['name']} #{r['id']} [{r['category']}] {got}")
    return tile_sheet(tiles, path, cols=4, labels=labels,
                      title="ScanNet scene0000_00: annotated furniture, scan crop (left) | exported mesh (right)")


# ---------------------------------------------------------------------------------------------- report


def _pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"


def _cm(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.1f}"


def _got(r: dict, a_objects: List[dict]) -> str:
    """What an annotated object was exported as: its match, or the object overlapping it most."""
    if r["matched"] is not None:
        return f"#{r['matched']} {r['reported']} ({r['source_category']})"
    if r["best_pred"] is None:
        return "missed"
    o = a_objects[r["best_pred"]]
    return f"missed (overlaps most: #{o['k']} {o['category']} ({o['source_category']}))"


def _met(ok: bool) -> str:
    return "**yes**" if ok else "**no**"


def report(sc: Optional[dict], sun: Optional[dict], wall: float, argv=None, resumed: bool = False) -> str:
    L = header("Real scans with labels: ScanNet scene0000_00 and SUN RGB-D 000017 through the default pipeline",
               script=__file__, argv=argv, libraries=("open3d", "torch"),
               preset="`scan_to_cad` defaults (`scan2cad run SCAN -o OUT`), bundled model, default database",
               notes=[f"wall time: {wall:.0f} s in all (pipeline runs, scoring, picture)"
                      + (" -- RESUMED from an earlier run: pipeline times not measured" if resumed else ""),
                      "goals (issue 14): furniture recall >= 90 % at IoU 0.5, category right >= 80 % of the matched, "
                      "<= 2 % of each object's points lost to floor removal and to wall removal"])
    L += ["How each figure is measured: see the script's docstring (point IoU over the input vertices, greedy "
          "one-to-one matching at IoU >= 0.5, the front end's own kept/removed points).", ""]
    if sc is not None:
        L += _scannet_section(sc)
    if sun is not None:
        L += _sun_section(sun)
    return "\n".join(L) + "\n"


def _scannet_section(sc: dict) -> List[str]:
    run = sc["run"]
    L = ["## ScanNet scene0000_00 (reconstructed room mesh, 81,369 vertices, 55 annotated objects)", ""]
    if not run["ok"]:
        return L + [f"The pipeline failed: {run['error']}", ""]
    rows, fur, issue = sc["rows"], sc["furniture"], sc["issue"]
    n_match = sum(r["matched"] is not None for r in rows)
    floor = np.array([r["lost_floor"] for r in rows])
    walls = np.array([r["lost_walls"] for r in rows])
    matched = [r for r in rows if r["matched"] is not None]
    L += ["| measure | value | goal | met |", "|---|---:|---:|---|",
          f"| furniture recall at IoU 0.5 (all {len(fur)} objects of our 9 categories) | {n_match}/{len(fur)} "
          f"({_pct(sc['recall'])}) | >= 90 % | {_met(sc['recall'] >= GOALS['recall'])} |",
          f"| recall, the {len(issue)} objects the issue names (bed, couch, tables, desk, stools, cabinets, "
          f"nightstands) | {_pct(sc['recall_issue'])} | >= 90 % | {_met(sc['recall_issue'] >= GOALS['recall'])} |",
          f"| precision (exported objects matched to furniture) | {sc['n_exported_furniture']}/{len(sc['exported'])} "
          f"({_pct(sc['precision'])}) | | |",
          f"| *secondary, unannotated vertices ignored*: furniture recall / precision at IoU 0.5 | "
          f"{sc['annotated']['found']}/{len(fur)} ({_pct(sc['annotated']['found'] / max(1, len(fur)))}) / "
          f"{sc['annotated']['matched_furniture']}/{sc['annotated']['n_pred']} "
          f"({_pct(sc['annotated']['matched_furniture'] / max(1, sc['annotated']['n_pred']))}) | | |",
          f"| category right, of the matched (reported category; \"unknown\" is wrong) | "
          f"{sum(r['reported'] == r['category'] for r in matched)}/{len(matched)} ({_pct(sc['category'])}) | "
          f">= 80 % | {_met(bool(matched) and sc['category'] >= GOALS['category'])} |",
          f"| retrieved source's category right, of the matched | {_pct(sc['source_category'])} | | |",
          f"| object points lost to floor removal: mean over objects / objects above 2 % | {_pct(np.nanmean(floor))} / "
          f"{int(np.sum(floor > 0.02))} of {len(rows)} | <= 2 % each | {_met(bool(np.all(floor <= 0.02)))} |",
          f"| object points lost to wall removal: mean over objects / objects above 2 % | {_pct(np.nanmean(walls))} / "
          f"{int(np.sum(walls > 0.02))} of {len(rows)} | <= 2 % each | {_met(bool(np.all(walls <= 0.02)))} |",
          f"| scan -> mesh median distance, annotated vertices to the matched mesh (median over matched, cm) | "
          f"{_cm(np.median([r['gt_cm'] for r in matched])) if matched else '-'} | | |",
          f"| pipeline time (`run_batch`, serial; model and default database loaded from the cache) | "
          f"{run['wall_s']:.1f} s | | |", ""]
    L += ["Stage times (s): " + ", ".join(f"{k} {v:.2f}" for k, v in run["stages"].items()) + ".",
          f"Support stage: {sc['support']['kind']}, {sc['support']['n_walls']} wall planes; its removal recomputed here "
          f"differs from its kept cloud at {sc['support_mismatch']} points.", ""]
    L += ["### Per furniture object", "",
          "Lost: of the object's vertices, to denoising; of those denoised, to the floor and to the wall removal; of those "
          "the support stage kept, in no exported object (\"left out\").", "",
          "| object | ours | vertices | lost denoise | lost floor | lost walls | left out | best IoU | exported as "
          "(source category) | scan->mesh cm: annotated / own points |",
          "|---|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        got = _got(r, a_objects=sc["exported"])
        dist = f"{_cm(r['gt_cm'])} / {_cm(r['own_cm'])}" if r["matched"] is not None else "-"
        L.append(f"| {r['name']} #{r['id']} | {r['category']} | {r['n']} | {_pct(r['lost_denoise'])} | "
                 f"{_pct(r['lost_floor'])} | {_pct(r['lost_walls'])} | {_pct(r['left_out'])} | {r['best_iou']:.2f} | "
                 f"{got} | {dist} |")
    L += ["", "### Exported objects", "",
          "| # | category (source category) | match | confidence | points | matched to | overlaps most | "
          "scan->mesh cm, own points |", "|---:|---|---|---:|---:|---|---|---:|"]
    for e in sc["exported"]:
        L.append(f"| {e['k']} | {e['category']} ({e['source_category']}) | {e['match']} | "
                 f"{e['confidence']:.2f} | {e['n_points']} | {e['matched'] or '-'} | {e['best'] or '-'} | "
                 f"{_cm(e['own_cm'])} |")
    L += ["", "The primary figures follow the official ScanNet convention: the IoU is counted over all vertices, "
          "so the vertices ScanNet left unannotated (label -1: e.g. many of a stool's leg vertices) count against "
          "a prediction that holds them. The secondary line leaves them out of both sides (neither in a "
          "prediction's size nor in the truth); a prediction lying wholly on unannotated vertices still counts "
          "as unmatched in its precision."]
    L += ["", "### Segmentation alone: other DBSCAN radii, the oversize mesh fallback, the mesh segmentation", "",
          "The segment step rerun on the support stage's cloud (gravity frame), nothing else changed: how many of the "
          f"{len(fur)} furniture objects come out as one instance (IoU >= 0.5), before any later filter.", "",
          "| segmentation | instances | furniture found | found, unannotated ignored (secondary) | "
          "clusters too large for one object | median best IoU |",
          "|---|---:|---:|---:|---:|---:|"]
    for s in sc["sweep"]:
        eps = ("DBSCAN alone, default radius (adaptive: 4 x the median spacing, at least 5 cm)" if s["eps"] is None else
               "no DBSCAN: mesh over-segmentation merged into objects (`mesh_segmentation = true`)" if s["eps"] == "mesh"
               else "default radius, clusters too large for one object segmented on the mesh "
                    "(`oversize_mesh_fallback = true`)" if s["eps"] == "fallback"
               else f"DBSCAN alone, {100 * s['eps']:.1f} cm")
        L.append(f"| {eps} | {s['n']} | {s['found']}/{len(fur)} | {s['found_annotated']}/{len(fur)} | "
                 f"{s['dropped_large']} | {s['median_best_iou']:.2f} |")
    L += ["", "### Category map (ScanNet name -> ours)", "",
          "| ours | ScanNet names |", "|---|---|"]
    for cat in sorted(set(CATEGORY_MAP.values())):
        L.append(f"| {cat} | {', '.join(sorted(n for n, c in CATEGORY_MAP.items() if c == cat))} |")
    L += ["", "Every other name (wall, floor, window, curtain, counter, door, toilet, refrigerator, sink, shower, small "
          "objects) is not furniture here; those objects still take part in the matching.", ""]
    if IMAGE.is_file():
        L += ["### Contact sheet", "", "![ScanNet contact sheet](../../docs/images/real_rooms_scannet.png)", "",
              "`docs/images/real_rooms_scannet.png`: per annotated furniture object, the scan crop (the room mesh's "
              "triangles of that object, in its colours, quantised) on the left and, on the right, the exported mesh "
              "it matched, or the exported object that overlaps it most (marked \"not matched\"), or nothing; one "
              "camera for both, from the room's centre side.", ""]
        counts = [len(sc["exported"]), sum(r["matched"] is not None for r in rows)]
        if LOOKED_AT["counts"] == counts:
            L += [LOOKED_AT["text"], ""]
        else:
            L += [f"(This run: {counts[0]} exported objects, {counts[1]} matched furniture; the picture has not been "
                  "looked at for these counts.)", ""]
    return L


def _sun_section(sun: dict) -> List[str]:
    run = sun["run"]
    L = ["## SUN RGB-D 000017 (one depth view, 50,000 points, 2 labelled boxes)", ""]
    if not run["ok"]:
        return L + [f"The pipeline failed: {run['error']}", ""]
    L += [f"Pipeline time {run['wall_s']:.1f} s; {len(sun['exported'])} objects exported; point IoU with the points "
          "inside each box more than 3 cm above its bottom (not a 3D box IoU).", "",
          "| box | ours | points | lost denoise | lost floor | lost walls | left out | best IoU | exported as (source "
          "category) | scan->mesh cm: box points / own points |", "|---|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    for r in sun["rows"]:
        got = _got(r, a_objects=sun["exported"])
        dist = f"{_cm(r['gt_cm'])} / {_cm(r['own_cm'])}" if r["matched"] is not None else "-"
        L.append(f"| {r['name']} | {r['category']} | {r['n']} | {_pct(r['lost_denoise'])} | {_pct(r['lost_floor'])} | "
                 f"{_pct(r['lost_walls'])} | {_pct(r['left_out'])} | {r['best_iou']:.2f} | {got} | {dist} |")
    L += ["", "| exported # | category (source category) | match | confidence | points | scan->mesh cm, own points |",
          "|---:|---|---|---:|---:|---:|"]
    for e in sun["exported"]:
        L.append(f"| {e['k']} | {e['category']} ({e['source_category']}) | {e['match']} | {e['confidence']:.2f} | "
                 f"{e['n_points']} | {_cm(e['own_cm'])} |")
    return L + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--db", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--no-image", action="store_true")
    ap.add_argument("--resume", action="store_true",
                    help="reuse the finished stages of an earlier run in --work (scoring only; times not measured)")
    args = ap.parse_args()
    if args.resume and args.work is None:
        ap.error("--resume needs --work")
    resources = {"model": args.model, "database": args.db}
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_real_rooms_"))
    scans = shared_root() / "data" / "scans"
    t0 = time.perf_counter()
    sc = sun = None
    if (scans / "scannet_scene0000_00").is_dir():
        print("ScanNet scene0000_00 ...", flush=True)
        sc = bench_scannet(scans / "scannet_scene0000_00", work, resources, not args.no_image, args.resume)
    if (scans / "sunrgbd_000017").is_dir():
        print("SUN RGB-D 000017 ...", flush=True)
        sun = bench_sunrgbd(scans / "sunrgbd_000017", work, resources, args.resume)
    if sc is None and sun is None:
        print(f"no real scans under {scans}: nothing measured", flush=True)
        return
    text = report(sc, sun, time.perf_counter() - t0, resumed=args.resume)
    publish(RESULTS, text)
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
