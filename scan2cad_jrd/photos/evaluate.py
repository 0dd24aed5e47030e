"""Accuracy figures of a reconstruction against known cameras and surfaces (tests, benchmarks).

* :func:`similarity_align` — the least-squares similarity (Umeyama) taking estimated camera centres
  onto the true ones (Open3D's point-to-point estimation with scaling).
* :func:`camera_centre_errors` — per-camera centre errors after that alignment.
* point-to-surface distances come from :func:`scan2cad_jrd.geometry.surface.point_mesh_distance`.
* :func:`accuracy_completeness` — accuracy (distance of reconstructed points to the surface) and
  completeness (share of true surface samples with a reconstructed point within a threshold).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.geometry.surface import point_mesh_distance
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.structures._checks import as_array


class CameraAlignment(NamedTuple):
    """gt_from_sfm : (4, 4) float64 similarity; errors : (N,) float64 centre errors in the true frame;
    scale : the similarity's scale factor."""

    gt_from_sfm: np.ndarray
    errors: np.ndarray
    scale: float


def similarity_align(source, target) -> np.ndarray:
    """(4, 4) float64 similarity ``T`` minimising ``sum |T(source_i) - target_i|^2`` (Umeyama).

    source, target : (N, 3) float64 corresponding points, N >= 3 and not all collinear.
    """
    o3d = open3d()

    src = as_array("source", source, np.float64, (None, 3))
    dst = as_array("target", target, np.float64, (len(src), 3))
    if len(src) < 3:
        raise ValueError(f"similarity_align needs at least 3 point pairs, got shape {src.shape}")
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=True)
    corres = o3d.utility.Vector2iVector(np.stack([np.arange(len(src))] * 2, axis=1).astype(np.int32))
    return np.asarray(
        est.compute_transformation(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src)),
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst)),
            corres,
        ),
        np.float64,
    )


def camera_centre_errors(sfm_centres, gt_centres) -> CameraAlignment:
    """Align ``sfm_centres`` (N, 3) to ``gt_centres`` (N, 3) by a similarity; return the errors."""
    src = as_array("sfm_centres", sfm_centres, np.float64, (None, 3))
    dst = as_array("gt_centres", gt_centres, np.float64, (len(src), 3))
    m = similarity_align(src, dst)
    moved = apply_transform(m, src)
    return CameraAlignment(m, np.linalg.norm(moved - dst, axis=1), float(np.cbrt(np.linalg.det(m[:3, :3]))))


class AccuracyCompleteness(NamedTuple):
    """accuracy_median, accuracy_mean : distance of the points to the surface; inlier_fraction :
    share of points within ``threshold``; completeness : share of true samples with a point within
    ``threshold``; threshold : the distance used."""

    accuracy_median: float
    accuracy_mean: float
    inlier_fraction: float
    completeness: float
    threshold: float


def accuracy_completeness(points, vertices, faces, surface_samples, threshold: float) -> AccuracyCompleteness:
    """Accuracy of ``points`` (N, 3) against the mesh and completeness over ``surface_samples`` (S, 3).

    All inputs in the same (true) frame; ``threshold`` in its units.
    """
    o3d = open3d()

    pts = as_array("points", points, np.float64, (None, 3))
    gt = as_array("surface_samples", surface_samples, np.float64, (None, 3))
    if len(pts) == 0:
        return AccuracyCompleteness(float("inf"), float("inf"), 0.0, 0.0, float(threshold))
    d = point_mesh_distance(pts, vertices, faces)
    if len(gt):
        a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt))
        b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        comp = float(np.mean(np.asarray(a.compute_point_cloud_distance(b)) <= threshold))
    else:
        comp = 0.0
    return AccuracyCompleteness(float(np.median(d)), float(d.mean()), float(np.mean(d <= threshold)), comp, float(threshold))


__all__ = [
    "CameraAlignment",
    "similarity_align",
    "camera_centre_errors",
    "AccuracyCompleteness",
    "accuracy_completeness",
]
