"""A watertight variant of an object: the boolean union of its parts, with manifold3d.

The merged ``mesh.ply`` keeps every part as its own closed shell, so parts that touch or overlap
(a leg entering a seat) intersect each other: fine to look at, wrong for 3D printing, volume or
inside/outside queries. The union removes the buried surfaces and leaves one closed, oriented,
self-intersection-free surface per connected solid (``Manifold.batch_boolean`` with
``OpType.Add``).

manifold3d only takes closed 2-manifold inputs. Each part is cleaned first (the pymeshlab
cleaning of :func:`scan2cad_jrd.export.meshes.clean_part`: duplicate vertices welded, degenerate
faces dropped, faces oriented outwards); a part that is still not a closed manifold (an open
panel, a triangle soup) is replaced by its convex hull (``Manifold.hull_points``), logged and
listed in :attr:`WatertightMesh.hull_parts`. Coordinates pass through manifold3d as float32.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import List, Sequence, Tuple

import manifold3d
import numpy as np

from scan2cad_jrd.errors import PathLike
from scan2cad_jrd.export.meshes import clean_part
from scan2cad_jrd.io.meshes import write_mesh
from scan2cad_jrd.structures import PartMesh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WatertightMesh:
    """The union of an object's parts.

    vertices : (V, 3) float64; faces : (F, 3) int64, outward oriented, every edge shared by exactly
    two faces; hull_parts : names of the parts replaced by their convex hull (not closed manifolds).
    """

    vertices: np.ndarray
    faces: np.ndarray
    hull_parts: Tuple[str, ...]


def _part_manifold(part: PartMesh, name: str) -> Tuple[manifold3d.Manifold, bool]:
    """``(manifold, is_hull)`` of one part: the cleaned part itself when it is a closed manifold,
    else its convex hull."""
    v, f = clean_part(part.vertices, part.faces, name)
    if len(f):
        mesh = manifold3d.Mesh(vert_properties=np.ascontiguousarray(v, np.float32),
                               tri_verts=np.ascontiguousarray(f, np.uint32))
        try:  # manifold3d >= 4 raises; older versions return a Manifold with an error status
            solid = manifold3d.Manifold(mesh)
            why = str(solid.status()).rsplit(".", 1)[-1]
            if solid.status() == manifold3d.Error.NoError and not solid.is_empty():
                return solid, False
        except manifold3d.ManifoldError as e:
            why = str(e)
    else:
        why = "no faces left after cleaning"
    if len(part.vertices) < 4:
        raise ValueError(f"part {name!r} has {len(part.vertices)} vertices: too few for a convex hull")
    log.warning("part %r is not a closed manifold (%s): its convex hull goes into the watertight union", name, why)
    return manifold3d.Manifold.hull_points(np.ascontiguousarray(part.vertices, np.float32)), True


def watertight_union(parts: Sequence[PartMesh]) -> WatertightMesh:
    """The boolean union of ``parts`` (see the module docstring). Raises ValueError when no part is
    given or the union is empty."""
    if not parts:
        raise ValueError("watertight_union needs at least one part (got 0)")
    solids: List[manifold3d.Manifold] = []
    hulls: List[str] = []
    for i, p in enumerate(parts):
        name = p.name or f"part {i}"
        solid, is_hull = _part_manifold(p, name)
        solids.append(solid)
        if is_hull:
            hulls.append(name)
    union = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add)
    if union.status() != manifold3d.Error.NoError or union.is_empty():
        raise ValueError(f"the union of {len(parts)} parts is empty ({union.status()})")
    out = union.to_mesh()
    v = np.asarray(out.vert_properties, np.float64)[:, :3]
    f = np.asarray(out.tri_verts, np.int64)
    return WatertightMesh(vertices=v, faces=f, hull_parts=tuple(hulls))


def write_watertight_mesh(path: PathLike, parts: Sequence[PartMesh]) -> Tuple[Path, WatertightMesh]:
    """Write the union of ``parts`` (a PLY, OBJ, STL or OFF by extension) atomically."""
    mesh = watertight_union(parts)
    return write_mesh(path, mesh.vertices, mesh.faces), mesh
