"""Connected components of triangle meshes after welding coincident vertices.

UV and normal seams duplicate vertices, so a mesh is first welded (vertices on one cell of a grid of
``weld_distance`` become one); two faces are connected when they share an edge of the welded mesh.
:func:`component_labels` serves the automatic segmentation of single meshes, :func:`component_boxes`
the proximity search (one tight box per component instead of one per part).
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import trimesh

from scan2cad_jrd.structures.cad_source import PartMesh


def face_components(vertices: np.ndarray, faces: np.ndarray, *, weld_distance: float,
                    vertex_group: Optional[np.ndarray] = None) -> np.ndarray:
    """(F,) int64 connected-component label of each face (labels 0 .. n-1, in no particular order).

    vertices : (V, 3); faces : (F, 3); vertex_group : (V,) int, vertices of different groups are
    never welded (so components never span two groups).
    """
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    keys = np.round(np.asarray(vertices, np.float64) / weld_distance).astype(np.int64)
    if vertex_group is not None:
        keys = np.column_stack([np.asarray(vertex_group, np.int64), keys])
    _, weld = np.unique(keys, axis=0, return_inverse=True)
    welded = weld.reshape(-1)[faces]
    adjacency = trimesh.graph.face_adjacency(faces=welded)
    return trimesh.graph.connected_component_labels(adjacency, node_count=len(faces)).astype(np.int64)


def component_labels(vertices: np.ndarray, faces: np.ndarray, *, weld_distance: float) -> np.ndarray:
    """(F,) int64 connected-component label of each face; labels are ordered by decreasing
    component area (ties by the order of discovery)."""
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    labels = face_components(vertices, faces, weld_distance=weld_distance)
    tri = np.asarray(vertices, np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    comp_area = np.bincount(labels, weights=area)
    order = np.lexsort((np.arange(len(comp_area)), -comp_area))  # largest first, ties by label
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels]


def component_boxes(parts: Sequence[PartMesh], *, weld_tolerance: float = 1e-6) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box of every connected component of every part, all parts in one pass.

    weld_tolerance : a fraction of the diagonal of all parts together. Returns ``(part, lo, hi)``:
    (C,) int64 the part of each component (ascending) and its (C, 3) box. Parts without faces have none.
    """
    if not parts:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    n_v = np.array([len(m.vertices) for m in parts])
    n_f = np.array([len(m.faces) for m in parts])
    offs = np.concatenate([[0], np.cumsum(n_v)[:-1]])
    vertices = np.concatenate([m.vertices for m in parts])
    faces = np.concatenate([m.faces + o for m, o in zip(parts, offs)])
    if len(faces) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    labels = face_components(vertices, faces, weld_distance=max(diag * weld_tolerance, 1e-12),
                             vertex_group=np.repeat(np.arange(len(parts)), n_v))
    face_part = np.repeat(np.arange(len(parts)), n_f)
    tri = vertices[faces]
    order = np.lexsort((labels, face_part))  # by part, then component
    lab = labels[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    lo = np.minimum.reduceat(tri.min(axis=1)[order], starts)
    hi = np.maximum.reduceat(tri.max(axis=1)[order], starts)
    return face_part[order][starts], lo, hi
