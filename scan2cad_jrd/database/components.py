"""Connected components of triangle meshes after welding coincident vertices.

UV and normal seams duplicate vertices, so a mesh is first welded (vertices on one cell of a grid of
``weld_distance`` become one); two faces are connected when they share an edge of the welded mesh.
:func:`component_labels` serves the automatic segmentation of single meshes; the proximity search
only needs boxes that cover a part tightly, so :func:`component_boxes` joins faces through shared
welded vertices (one sparse-graph pass) rather than shared edges.
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from scan2cad_jrd.structures.cad_source import PartMesh


def weld(vertices: np.ndarray, weld_distance: float) -> np.ndarray:
    """(V,) int64 index of each vertex after welding (vertices on one cell of a grid of
    ``weld_distance`` share an index; indices 0 .. n-1 in the order of their sorted cells)."""
    q = np.round(np.asarray(vertices, np.float64) / weld_distance).astype(np.int64)
    if len(q) == 0:
        return np.zeros(0, np.int64)
    q -= q.min(axis=0)
    if q.max() < 2**21:  # one int64 key per cell: a 1-D unique instead of a row-wise one
        _, inv = np.unique((q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2], return_inverse=True)
    else:
        _, inv = np.unique(q, axis=0, return_inverse=True)
    return inv.reshape(-1).astype(np.int64)


def face_components(vertices: np.ndarray, faces: np.ndarray, *, weld_distance: float) -> np.ndarray:
    """(F,) int64 connected-component label of each face (faces sharing an edge of the welded mesh
    are connected; labels 0 .. n-1, in no particular order); vertices : (V, 3); faces : (F, 3)."""
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    welded = weld(vertices, weld_distance)[faces]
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


def vertex_pieces(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """(F,) int64 label of the piece of each face: faces joined through shared vertex indices
    (one sparse-graph pass, linear in the mesh size)."""
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, vertex_label = connected_components(graph, directed=False)
    return vertex_label[faces[:, 0]].astype(np.int64)


def component_boxes(parts: Sequence[PartMesh], *, weld_tolerance: float = 1e-6) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box of every connected piece of every part, all parts in one pass: boxes that together
    hold every face of the part, tight even when the part is made of scattered pieces.

    A piece is the faces joined through shared vertices after welding each part on a grid of
    ``weld_tolerance`` of the diagonal of all parts (so seams do not split it). Returns
    ``(part, lo, hi)``: (C,) int64 the part of each piece (ascending) and its (C, 3) box. Parts
    without faces have none.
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
    distance = max(float(np.linalg.norm(np.ptp(vertices, axis=0))) * weld_tolerance, 1e-12)
    welded, base = [], 0
    for m in parts:  # each part welded on its own, its indices after the previous part's
        w = weld(m.vertices, distance) + base
        welded.append(w)
        base = int(w.max()) + 1 if len(w) else base
    labels = vertex_pieces(base, np.concatenate(welded)[faces])  # no piece spans two parts
    face_part = np.repeat(np.arange(len(parts)), n_f)
    tri = vertices[faces]
    order = np.lexsort((labels, face_part))  # by part, then component
    lab = labels[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    lo = np.minimum.reduceat(tri.min(axis=1)[order], starts)
    hi = np.maximum.reduceat(tri.max(axis=1)[order], starts)
    return face_part[order][starts], lo, hi
