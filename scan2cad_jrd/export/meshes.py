"""Deformed CAD meshes for export: per-part deformation, scan-frame placement, cleaning, files.

For one object, the retrieved source's **own part meshes** are deformed by the predicted per-part
box parameters (vertex ``v`` of part ``p`` has box-local coordinate ``u = (v - c_p) / h_p`` from
the source's default boxes and moves to ``c'_p + h'_p ⊙ u``) or, for a Neural Cages model, by its
deformed cage (every vertex moves by its mean-value coordinates in the source's cage:
:func:`deform_source_cage`), then mapped into the scan frame by ``world_from_object``. Written per
object:

* ``mesh.glb``: glTF's frame (+Y up), one named node and one label-coloured material per part
  (:mod:`scan2cad_jrd.export.gltf`);
* ``mesh.ply`` / ``mesh.obj``: all parts merged into one mesh cleaned with pymeshlab (duplicate and
  unreferenced vertices, duplicate and zero-area faces removed; faces re-oriented coherently and
  outwards; vertex normals), in the scan's frame (Z up, like the scan points); the OBJ holds one
  object and group (``o``/``g``) per part, named after the part.

and per scan one ``scene.glb`` (glTF frame) with a node per object holding its part nodes
``<instance>_<source>_<part>``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import trimesh

from scan2cad_jrd import deps
from scan2cad_jrd.export.gltf import node_name, write_object_glb, write_scene_objects_glb
from scan2cad_jrd.geometry.cage import CageFit, cage_move_points
from scan2cad_jrd.geometry.deform import deform_points
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.io.atomic import atomic_path
from scan2cad_jrd.structures import CADSource, PartMesh
from scan2cad_jrd.structures._checks import as_array

logger = logging.getLogger(__name__)

#: Part colours (RGB in [0, 1]) cycled by part index in the GLB files and previews.
PART_PALETTE = np.array([
    [0.90, 0.45, 0.30], [0.30, 0.55, 0.85], [0.40, 0.75, 0.40], [0.85, 0.75, 0.30],
    [0.65, 0.45, 0.80], [0.35, 0.75, 0.75], [0.85, 0.50, 0.65], [0.60, 0.60, 0.55],
])


def part_colors(n: int) -> np.ndarray:
    """(n, 3) float64 palette colours for n parts."""
    return PART_PALETTE[np.arange(n) % len(PART_PALETTE)]


def box_local_coordinates(source: CADSource) -> Tuple[np.ndarray, np.ndarray]:
    """All part vertices of ``source`` in box-local coordinates.

    Returns ``(local (V, 3) float64, part_index (V,) int64)``, parts concatenated in order. An axis
    with zero default half-extent (a flat part) gets ``u = 0`` on that axis, so the part stays flat
    at the deformed centre.
    """
    verts = np.concatenate([m.vertices for m in source.parts])
    part = np.concatenate([np.full(len(m.vertices), i, np.int64) for i, m in enumerate(source.parts)])
    c = source.box_centers[part]
    h = source.box_half_extents[part]
    safe = np.where(h > 0, h, 1.0)
    local = np.where(h > 0, (verts - c) / safe, 0.0)
    return local, part


def _placed(source: CADSource, moved: np.ndarray, m: np.ndarray) -> List[PartMesh]:
    """The source's parts with their concatenated vertices replaced by ``moved`` (V, 3) and mapped
    by ``m``; a reflection (negative determinant) flips the faces so they keep facing outwards."""
    moved = apply_transform(m, moved)
    flip = np.linalg.det(m[:3, :3]) < 0
    out, start = [], 0
    for mesh in source.parts:
        n = len(mesh.vertices)
        faces = mesh.faces[:, ::-1] if flip else mesh.faces
        out.append(PartMesh(vertices=moved[start:start + n], faces=faces.copy(), name=mesh.name, label=mesh.label))
        start += n
    return out


def _placement(world_from_object: Optional[np.ndarray]) -> np.ndarray:
    return np.eye(4) if world_from_object is None else as_array("world_from_object", world_from_object, np.float64, (4, 4))


def deform_source_parts(source: CADSource, part_parameters: np.ndarray,
                        world_from_object: Optional[np.ndarray] = None) -> List[PartMesh]:
    """The source's part meshes deformed by ``part_parameters`` and placed by ``world_from_object``.

    part_parameters : (P, 6) float ``(cx, cy, cz, hx, hy, hz)`` per part, canonical frame.
    world_from_object : (4, 4) float similarity (default identity). A reflection (negative
    determinant) flips the faces so they keep facing outwards.
    Returns P PartMesh (names and labels kept), vertices (V_p, 3) float64.
    """
    params = as_array("part_parameters", part_parameters, np.float64, (source.n_parts, 6))
    if np.any(params[:, 3:] < 0):
        raise ValueError(f"part_parameters half-extents must be >= 0 (shape {params.shape})")
    m = _placement(world_from_object)
    local, part = box_local_coordinates(source)
    return _placed(source, deform_points(local, part, params), m)


def deform_source_cage(source: CADSource, cage: CageFit,
                       world_from_object: Optional[np.ndarray] = None) -> List[PartMesh]:
    """The source's part meshes moved by a Neural Cages deformation and placed by ``world_from_object``.

    cage : the source's rest cage and its deformed vertices (canonical frame; the rest cage is the
    one around the source's samples the model deformed, e.g. ``SourceIndex.batch.cage`` of a
    prepared index). Every mesh vertex keeps its mean-value coordinates in the cage
    (:func:`~scan2cad_jrd.geometry.cage.cage_move_points`), so an undeformed cage returns the meshes
    as they are. Returns P PartMesh (names and labels kept), vertices (V_p, 3) float64.
    """
    if not isinstance(cage, CageFit):
        raise ValueError(f"cage must be a CageFit, got {type(cage).__name__}")
    m = _placement(world_from_object)
    verts = np.concatenate([np.asarray(p.vertices, np.float64) for p in source.parts])
    return _placed(source, cage_move_points(verts, cage), m)


#: what deforms a source for export: (P, 6) part boxes, or a cage deformation
SourceDeformation = Union[np.ndarray, CageFit]


def deformed_source_meshes(source: CADSource, deformation: SourceDeformation,
                           world_from_object: Optional[np.ndarray] = None) -> List[PartMesh]:
    """:func:`deform_source_cage` for a :class:`~scan2cad_jrd.geometry.cage.CageFit`, else
    :func:`deform_source_parts` with ``deformation`` as the (P, 6) part boxes."""
    if isinstance(deformation, CageFit):
        return deform_source_cage(source, deformation, world_from_object)
    return deform_source_parts(source, deformation, world_from_object)


@dataclass(frozen=True)
class CleanMesh:
    """A cleaned triangle mesh.

    vertices : (V, 3) float64; faces : (F, 3) int64; vertex_normals : (V, 3) float64 unit;
    face_part : (F,) int64 and vertex_part : (V,) int64, the part index of each face / vertex.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    face_part: np.ndarray
    vertex_part: np.ndarray


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    # Divergence theorem on the triangle fan from the origin: one line of numpy, no library needed.
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def clean_part(vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> Tuple[np.ndarray, np.ndarray]:
    """Clean one part with pymeshlab: duplicate vertices/faces, zero-area faces and unreferenced
    vertices removed, faces oriented coherently (and outwards when the part encloses a volume).

    vertices (V, 3) float, faces (F, 3) int → ``(vertices (V', 3) float64, faces (F', 3) int64)``.
    """
    pymeshlab = deps.pymeshlab()
    v = as_array(f"{name} vertices", vertices, np.float64, (None, 3))
    f = as_array(f"{name} faces", faces, np.int32, (None, 3))
    if len(f) == 0:
        return v[:0].copy(), np.zeros((0, 3), np.int64)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    try:
        ms.meshing_re_orient_faces_coherently()
    except pymeshlab.PyMeshLabException as e:  # non-manifold: orientation left as it was
        logger.warning("%s: faces not re-oriented (%s)", name, e)
    cur = ms.current_mesh()
    v2 = np.asarray(cur.vertex_matrix(), np.float64)
    f2 = np.asarray(cur.face_matrix(), np.int64)
    if len(f2) and _signed_volume(v2, f2) < 0:
        f2 = f2[:, ::-1].copy()
    return v2, f2


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3) via pymeshlab's ``compute_normal_per_vertex``."""
    pymeshlab = deps.pymeshlab()
    if len(f) == 0:
        return np.zeros_like(v)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    ms.compute_normal_per_vertex(weightmode="By Area")
    n = np.asarray(ms.current_mesh().vertex_normal_matrix(), np.float64)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.where(norm > 0, norm, 1.0), 0.0)


def merge_clean(parts: Sequence[PartMesh]) -> CleanMesh:
    """One cleaned mesh of all ``parts``: each part cleaned alone (so separate watertight parts stay
    watertight instead of being welded into non-manifold edges), then concatenated, with normals."""
    vs, fs, fp, vp, off = [], [], [], [], 0
    for i, p in enumerate(parts):
        v, f = clean_part(p.vertices, p.faces, p.name or f"part {i}")
        vs.append(v)
        fs.append(f + off)
        fp.append(np.full(len(f), i, np.int64))
        vp.append(np.full(len(v), i, np.int64))
        off += len(v)
    v = np.concatenate(vs) if vs else np.zeros((0, 3))
    f = np.concatenate(fs) if fs else np.zeros((0, 3), np.int64)
    if len(f) == 0:
        raise ValueError("the merged mesh has no faces left after cleaning")
    return CleanMesh(vertices=v, faces=f, vertex_normals=_vertex_normals(v, f), face_part=np.concatenate(fp),
                     vertex_part=np.concatenate(vp))


def write_clean_mesh(path: Path, mesh: CleanMesh, vertex_colors: Optional[np.ndarray] = None,
                     part_names: Optional[Sequence[str]] = None) -> Path:
    """Write a CleanMesh with its vertex normals as PLY (binary) or OBJ, atomically.

    vertex_colors : PLY only. part_names : OBJ only: one object and group (``o <name>`` / ``g <name>``) per part (indices of
    ``mesh.face_part``), in part order; without it the OBJ is one unnamed mesh.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise ValueError(f"write_clean_mesh writes .ply or .obj, got {path.name!r}")
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            tm = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, vertex_normals=mesh.vertex_normals,
                                 process=False)
            if vertex_colors is not None:
                tm.visual = trimesh.visual.ColorVisuals(tm, vertex_colors=np.asarray(vertex_colors))
            tmp.write_bytes(tm.export(file_type="ply", encoding="binary", vertex_normal=True))
        else:
            tmp.write_text(_obj_text(mesh, part_names), encoding="utf-8")
    return path


def _obj_text(mesh: CleanMesh, part_names: Optional[Sequence[str]]) -> str:
    """OBJ text of ``mesh`` with its own vertex normals (``vn``, one per vertex, faces ``a//a``) and,
    with ``part_names``, one ``o``/``g`` pair per part (``g`` for readers that only know groups).

    Written here rather than by trimesh: trimesh's OBJ export of a scene re-derives the vertex
    normals of every part (they differed from the mesh's own by up to 0.76 on a real object), so
    the OBJ disagreed with the PLY written from the same mesh."""
    n_parts = int(mesh.face_part.max(initial=-1)) + 1
    if part_names is not None and len(part_names) < n_parts:
        raise ValueError(f"{len(part_names)} part names for a mesh with {n_parts} parts")
    v = np.asarray(mesh.vertices, np.float64)
    n = np.asarray(mesh.vertex_normals, np.float64)
    lines = ["# scan2cad_jrd"]
    lines += [f"v {a:.9f} {b:.9f} {c:.9f}" for a, b, c in v]
    lines += [f"vn {a:.9f} {b:.9f} {c:.9f}" for a, b, c in n]

    def faces_text(faces: np.ndarray) -> List[str]:
        return [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (np.asarray(faces, np.int64) + 1)]

    if part_names is None:
        lines += faces_text(mesh.faces)
    else:
        used = set()
        for i in range(n_parts):
            faces = mesh.faces[mesh.face_part == i]
            if len(faces) == 0:
                continue
            name = node_name(part_names[i] or f"part_{i}")
            while name in used:
                name += "_"
            used.add(name)
            lines += [f"o {name}", f"g {name}"] + faces_text(faces)
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ObjectMeshes:
    """The files and meshes exported for one object.

    parts : the deformed part meshes in the scan frame; mesh : the cleaned merged mesh.
    """

    glb: Path
    ply: Path
    obj: Path
    parts: Tuple[PartMesh, ...]
    mesh: CleanMesh


def export_object_meshes(folder: Path, source: CADSource, part_parameters: SourceDeformation,
                         world_from_object: np.ndarray) -> ObjectMeshes:
    """Write ``mesh.glb``, ``mesh.ply`` and ``mesh.obj`` of one object into ``folder``.

    part_parameters : the (P, 6) deformed part boxes, or a
    :class:`~scan2cad_jrd.geometry.cage.CageFit` for a Neural Cages model (:func:`deformed_source_meshes`)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    parts = deformed_source_meshes(source, part_parameters, world_from_object)
    colors = part_colors(len(parts))
    glb = write_object_glb(folder / "mesh.glb", parts)
    mesh = merge_clean(parts)
    vcol = np.round(colors[mesh.vertex_part] * 255).astype(np.uint8)
    ply = write_clean_mesh(folder / "mesh.ply", mesh, vertex_colors=vcol)
    obj = write_clean_mesh(folder / "mesh.obj", mesh, part_names=[p.name for p in parts])
    return ObjectMeshes(glb=glb, ply=ply, obj=obj, parts=tuple(parts), mesh=mesh)


def write_scene(path: Path, objects: Sequence[Tuple[object, str, Sequence[PartMesh]]]) -> Path:
    """One glTF-frame GLB with every object of a scan: ``objects`` = ``(instance, source_id, parts)``
    in the scan frame; see :func:`scan2cad_jrd.export.gltf.write_scene_objects_glb`."""
    if not objects:
        raise ValueError("write_scene needs at least one object (got 0)")
    return write_scene_objects_glb(path, objects)
