"""Screened Poisson surface reconstruction of a point cloud (Open3D): what a user gets from a partial
scan without any CAD (the Poisson row of ``scan2cad eval``, the demo's no-CAD baseline).

Duplicate points are dropped, normals estimated with Open3D (PCA over k neighbours), oriented
consistently over the surface (Open3D's tangent-plane propagation) and then given the global sign
under which most normals face away from the object's centre and upwards — the side a sensor outside
and above the object sees (no camera positions are needed). Open3D's screened Poisson reconstruction
(``create_from_point_cloud_poisson``) follows; vertices whose octree density lies below a quantile
are trimmed (the extrapolated surface far from any point), and so is everything outside the points'
bounding box grown by a margin. :func:`poisson_samples` samples the mesh (trimesh, seeded); the
evaluation row is :func:`scan2cad_jrd.training.evaluate.evaluate_poisson`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.geometry.surface import sample_surface, surface_area

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoissonConfig:
    """depth : Poisson octree depth (7–8 for unit-diagonal objects). normal_knn : neighbours of the
    normal estimate and of the orientation propagation. density_quantile : trim vertices below this
    quantile of the Poisson density. bbox_margin : keep the mesh within the scan's bounding box grown
    by this fraction of its diagonal. n_samples : points sampled on the mesh. seed : sampling seed."""

    depth: int = 7
    normal_knn: int = 16
    density_quantile: float = 0.1
    bbox_margin: float = 0.05
    n_samples: int = 2048
    seed: int = 0

    def __post_init__(self) -> None:
        if not 4 <= self.depth <= 12 or self.normal_knn < 3 or self.n_samples < 1:
            raise ValueError(f"need 4 <= depth <= 12, normal_knn >= 3, n_samples >= 1; got {self}")
        if not 0.0 <= self.density_quantile < 1.0 or self.bbox_margin < 0:
            raise ValueError("density_quantile must be in [0, 1) and bbox_margin >= 0")


class PoissonMesh(NamedTuple):
    """vertices : (V, 3) float64; faces : (F, 3) int64 (empty when the reconstruction failed)."""

    vertices: np.ndarray
    faces: np.ndarray


def oriented_normals(points: np.ndarray, knn: int = 16) -> np.ndarray:
    """(N, 3) float64 unit normals of ``points`` (N, 3), consistently oriented, facing outward/up."""
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    k = int(min(knn, max(3, len(points) - 1)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=k))
    try:
        pcd.orient_normals_consistent_tangent_plane(k)
    except RuntimeError as e:  # degenerate neighbourhood graphs: keep the unpropagated PCA normals
        logger.debug("normal propagation failed (%s); using per-point PCA normals", e)
    n = np.asarray(pcd.normals)
    centre = (points.min(0) + points.max(0)) / 2
    radial = points - centre
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
    prefer = radial + np.array([0.0, 0.0, 0.5])  # away from the centre, biased upwards
    if np.sum(np.einsum("ij,ij->i", n, prefer)) < 0:
        n = -n
    return n


def poisson_mesh(points: np.ndarray, config: PoissonConfig = PoissonConfig()) -> PoissonMesh:
    """Screened Poisson surface of ``points`` (N, 3) after normal estimation, density-trimmed and
    cropped to the points' grown bounding box."""
    o3d = open3d()
    pts = np.unique(np.asarray(points, np.float64), axis=0)
    if len(pts) < 16 or not np.all(np.isfinite(pts)):
        raise ValueError(f"Poisson reconstruction needs >= 16 finite distinct points, got shape {pts.shape}")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.normals = o3d.utility.Vector3dVector(oriented_normals(pts, config.normal_knn))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=config.depth, n_threads=1)
    dens = np.asarray(dens)
    if len(dens) and config.density_quantile > 0:
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, config.density_quantile))
    lo, hi = pts.min(0), pts.max(0)
    grow = config.bbox_margin * float(np.linalg.norm(hi - lo))
    mesh = mesh.crop(o3d.geometry.AxisAlignedBoundingBox(lo - grow, hi + grow))
    mesh.remove_unreferenced_vertices()
    return PoissonMesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.triangles, np.int64))


def poisson_samples(points: np.ndarray, config: PoissonConfig = PoissonConfig()) -> Optional[np.ndarray]:
    """(n_samples, 3) float32 surface samples of the Poisson mesh of ``points``, or None when the
    trimmed mesh has no area left."""
    m = poisson_mesh(points, config)
    if len(m.faces) == 0 or not surface_area(m.vertices, m.faces) > 0:
        return None
    return sample_surface(m.vertices, m.faces, config.n_samples, config.seed).points.astype(np.float32)


__all__ = ["PoissonConfig", "PoissonMesh", "oriented_normals", "poisson_mesh", "poisson_samples"]
