"""Checked mesh I/O with trimesh: multi-part scenes (GLB/GLTF, OBJ groups) and single meshes.

Readers return the project's Z-up frame: ``up_axis="y"`` rotates a Y-up file (the glTF convention,
e.g. Poly Haven) by +90 degrees about X, mapping +Y to +Z and +Z (glTF's front) to -Y, which is
also the project's canonical front. ``up_axis=None`` (the default) follows the file's format
(+Y for ``.glb``/``.gltf``, +Z otherwise) and ``"auto"`` decides from the geometry
(:mod:`scan2cad_jrd.io.up_axis`). GLB files are written in glTF's frame (+Y up, metres): the
project's +Z becomes glTF's +Y and the project's -Y (the canonical front) glTF's +Z.
Bad files raise :class:`~scan2cad_jrd.errors.InputError` naming the file and the reason; every
write is atomic.
"""
from __future__ import annotations

import json
import logging
import struct
import warnings
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import trimesh

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.io.atomic import atomic_path
from scan2cad_jrd.io.checks import check_input_file, read_head, wrong_format
from scan2cad_jrd.io.headers import parse_ply_header
from scan2cad_jrd.io.up_axis import check_up_axis, convention_up_axis, decide_up_axis, upright_evidence
from scan2cad_jrd.structures import PartMesh

log = logging.getLogger(__name__)

MESH_SUFFIXES = frozenset({".ply", ".obj", ".stl", ".off", ".glb", ".gltf"})
WRITE_SUFFIXES = frozenset({".ply", ".obj", ".stl", ".off", ".glb"})

# +90 degrees about X: (x, y, z) -> (x, -z, y). Right-handed (det = +1).
Z_UP_FROM_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def up_rotation(up_axis: str) -> np.ndarray:
    """(3, 3) float64 rotation taking a file's ``up_axis`` ("z" or "y") to the project's Z-up frame."""
    if up_axis == "z":
        return np.eye(3)
    if up_axis == "y":
        return Z_UP_FROM_Y_UP.copy()
    raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")


def _checked_up_choice(up_axis: Optional[str]) -> Optional[str]:
    if up_axis is not None:
        check_up_axis(up_axis)
    return up_axis


def _check_scale(units_scale: float) -> float:
    s = float(units_scale)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"units_scale must be a positive finite number, got {units_scale!r}")
    return s


# ----------------------------------------------------------------------------------------- reading


def _sniff_mesh(path: Path) -> None:
    """Reject files whose first bytes do not match their extension."""
    suffix = path.suffix.lower()
    head = read_head(path, 1024)
    if suffix == ".ply":
        parse_ply_header(path)
    elif suffix == ".glb":
        if not head.startswith(b"glTF"):
            raise wrong_format(path, "a binary glTF (GLB) file", head)
        if len(head) < 20:
            raise InputError("truncated GLB: shorter than its 20-byte header", path)
        total = struct.unpack("<I", head[8:12])[0]
        have = path.stat().st_size
        if have < total:
            raise InputError(f"truncated GLB: the header declares {total} bytes, the file has {have}", path)
    elif suffix == ".gltf":
        if not head.lstrip().startswith(b"{"):
            raise wrong_format(path, "a glTF JSON file", head)
    elif suffix == ".stl":
        size = path.stat().st_size
        binary_ok = size >= 84 and size == 84 + 50 * struct.unpack("<I", read_head(path, 84)[80:84])[0]
        if not binary_ok and not head.lstrip().lower().startswith(b"solid"):
            raise wrong_format(path, "an STL file (binary size mismatch and no 'solid' keyword)", head)
    elif suffix == ".off":
        if not head.lstrip().upper().startswith((b"OFF", b"COFF", b"NOFF", b"CNOFF")):
            raise wrong_format(path, "an OFF file", head)
    elif suffix == ".obj":
        if b"\x00" in head:
            raise wrong_format(path, "a (text) OBJ file", head)


def _gltf_json(path: Path) -> Dict:
    """The JSON document of a GLB/GLTF file (just the first chunk of a GLB)."""
    if path.suffix.lower() == ".gltf":
        return json.loads(path.read_text("utf-8"))
    head = read_head(path, 20)
    length, kind = struct.unpack("<II", head[12:20])
    if kind != 0x4E4F534A:  # b"JSON"
        raise InputError("corrupt GLB: the first chunk is not JSON", path)
    with open(path, "rb") as f:
        f.seek(20)
        return json.loads(f.read(length))


def _gltf_node_order(path: Path) -> List[str]:
    """Node names in file order. trimesh's scene graph lists glTF nodes in reverse traversal order,
    and part order is meaningful (the IKEA parts are numbered), so the order is read from the file."""
    try:
        doc = _gltf_json(path)
    except (ValueError, UnicodeDecodeError, struct.error) as e:
        raise InputError(f"corrupt glTF JSON ({e})", path) from e
    return [n.get("name", "") for n in doc.get("nodes", [])]


def _obj_split(path: Path) -> Tuple[Dict, List[str]]:
    """How to split an OBJ into parts: by ``o`` objects when it has several, else by ``g`` groups.

    Returns the trimesh loader options and the part names in file order (trimesh reverses them).
    """
    objects: List[str] = []
    groups: List[str] = []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("o "):
                name = line[2:].strip()
                if name not in objects:
                    objects.append(name)
            elif line.startswith("g "):
                name = line[2:].strip()
                if name not in groups:
                    groups.append(name)
    if len(objects) > 1:
        return {"split_objects": True}, objects
    if len(groups) > 1:
        return {"split_groups": True}, groups
    return {}, objects or groups  # one part, named after its only object/group if it has one


def _load_scene(path: Path):
    """Load ``path`` with trimesh as a Scene; returns ``(scene, node names in file order)``."""
    suffix = path.suffix.lower()
    kwargs: Dict = {"process": False, "maintain_order": True}
    order: List[str] = []
    if suffix == ".obj":
        split, order = _obj_split(path)
        kwargs.update(split)
    elif suffix in (".glb", ".gltf"):
        order = _gltf_node_order(path)
    try:
        with warnings.catch_warnings():
            # trimesh's OBJ reader takes a NaN median over the vertices a split object does not use
            # (one group per part with normals): harmless, the part's own vertices are right
            warnings.filterwarnings("ignore", "All-NaN slice encountered", RuntimeWarning)
            warnings.filterwarnings("ignore", "invalid value encountered in cast", RuntimeWarning)
            scene = trimesh.load(str(path), file_type=suffix[1:], force="scene", **kwargs)
    except Exception as e:  # trimesh raises many exception types for bad files
        raise InputError(f"could not be read as {suffix[1:].upper()} ({type(e).__name__}: {e})", path) from e
    return scene, order


def _check_geometry(node, geom, path: Path) -> None:
    """InputError unless ``geom`` has (V, 3) vertices and (F, 3) faces inside them (a corrupt file
    can give trimesh 2-column vertices or faces naming vertices that are not there)."""
    v, f = np.asarray(geom.vertices), np.asarray(geom.faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"part {node!r} has vertices of shape {v.shape}, expected (V, 3)", path)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"part {node!r} has faces of shape {f.shape}, expected (F, 3)", path)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"part {node!r} has faces naming vertex {int(f.max())} (or a negative one) of "
                         f"{len(v)} vertices", path)


def read_trimesh_parts(path: PathLike, *, up_axis: Optional[str] = None,
                       units_scale: float = 1.0) -> List[Tuple[str, Any]]:
    """Read a mesh file as ``(name, trimesh.Trimesh)`` pairs in the project frame, visuals kept.

    Same parts, order, names, up-axis choices and checks as :func:`read_mesh_parts` (which wraps
    this); the meshes keep their colours/textures so callers that need them (``read_scan``) can.
    """
    choice = _checked_up_choice(up_axis)
    scale = _check_scale(units_scale)
    p = check_input_file(path, MESH_SUFFIXES, "mesh")
    out = _read_file_frame_parts(p, scale)
    if choice is None:
        axis = convention_up_axis(p)
    elif choice == "auto":
        v, f = merge_parts([PartMesh(np.asarray(g.vertices), np.asarray(g.faces)) for _, g in out])
        evidence = upright_evidence(v, f)
        axis = decide_up_axis(evidence, convention_up_axis(p))
        log.info("%s: +%s up (%s)", p, axis.upper(), evidence.describe())
    else:
        axis = choice
    if axis != "z":
        rot = np.eye(4)
        rot[:3, :3] = up_rotation(axis)
        for _, geom in out:
            geom.apply_transform(rot)
    return out


def _read_file_frame_parts(p: Path, scale: float) -> List[Tuple[str, Any]]:
    """The parts of a checked mesh file in the file's own axes, scaled by ``scale``."""
    _sniff_mesh(p)
    scene, order = _load_scene(p)
    rank = {name: i for i, name in enumerate(order)}
    nodes = list(scene.graph.nodes_geometry)
    nodes.sort(key=lambda n: rank.get(n, len(rank)))
    suffix = p.suffix.lower()
    file_from_node_scale = np.diag([scale, scale, scale, 1.0])
    out: List[Tuple[str, Any]] = []
    skipped: List[str] = []
    for node in nodes:
        world_from_node, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            skipped.append(f"{node} ({type(geom).__name__})")
            continue
        _check_geometry(node, geom, p)
        geom = geom.copy()
        if suffix == ".stl":
            geom.merge_vertices()  # STL stores each triangle's corners separately
        elif suffix == ".obj":
            geom.remove_unreferenced_vertices()  # split OBJ parts share the whole vertex list
        if not np.all(np.isfinite(geom.vertices)):
            raise InputError(f"part {node!r} has NaN or inf vertex coordinates", p)
        geom.apply_transform(file_from_node_scale @ np.asarray(world_from_node, np.float64))
        name = str(node)
        if len(nodes) == 1 and suffix in (".ply", ".stl", ".off"):
            name = p.stem
        elif len(nodes) == 1 and suffix == ".obj":
            name = order[0] if order else p.stem
        out.append((name, geom))
    if not out:
        if suffix == ".ply" and parse_ply_header(p).count("face") == 0:
            raise InputError("mesh has no faces (a point-only PLY; read it with read_points)", p)
        raise InputError("mesh has no faces (no triangle geometry found)", p)
    if skipped:
        log.warning("%s: skipped %d node(s) without faces: %s", p, len(skipped), ", ".join(skipped[:5]))
    return out


def read_mesh_parts(path: PathLike, *, up_axis: Optional[str] = None, units_scale: float = 1.0) -> List[PartMesh]:
    """Read a mesh file as a list of named parts.

    GLB/GLTF: one part per scene node carrying a mesh, named after the node, with the node's world
    transform applied, in the file's node order. OBJ: one part per ``o`` object (or ``g`` group when
    there is at most one object). PLY/STL/OFF: one part named after the file stem.

    up_axis : None for the file format's convention (+Y up for GLB/GLTF as glTF prescribes, +Z up
    otherwise), "z" (the project's frame), "y" (rotated to Z-up: +Y -> +Z, +Z -> -Y) or "auto"
    (decided from the geometry, see :mod:`scan2cad_jrd.io.up_axis`; the convention breaks ties).
    units_scale : factor taking file units to metres (0.001 for millimetres).
    Returns parts with vertices (V, 3) float64 and faces (F, 3) int64 (polygons triangulated).
    Raises InputError for a missing/unreadable/corrupt file or one without any faces.
    """
    p = Path(path)
    parts: List[PartMesh] = []
    for name, geom in read_trimesh_parts(p, up_axis=up_axis, units_scale=units_scale):
        try:
            parts.append(PartMesh(vertices=np.asarray(geom.vertices, np.float64), faces=np.asarray(geom.faces, np.int64), name=name))
        except ValueError as e:
            raise InputError(f"bad geometry in part {name!r}: {e}", p) from e
    log.debug("%s: read %d part(s), %d faces", p, len(parts), sum(len(m.faces) for m in parts))
    return parts


def read_mesh(path: PathLike, *, up_axis: Optional[str] = None,
              units_scale: float = 1.0) -> Tuple[np.ndarray, np.ndarray]:
    """Read a mesh file with all parts merged.

    Returns ``(vertices (V, 3) float64, faces (F, 3) int64)``; see :func:`read_mesh_parts`.
    """
    return merge_parts(read_mesh_parts(path, up_axis=up_axis, units_scale=units_scale))


def merge_parts(parts: Sequence[PartMesh]) -> Tuple[np.ndarray, np.ndarray]:
    """Concatenate parts into ``(vertices (V, 3) float64, faces (F, 3) int64)``."""
    if not parts:
        raise ValueError("merge_parts needs at least one part (got 0)")
    offsets = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    verts = np.concatenate([m.vertices for m in parts])
    faces = np.concatenate([m.faces + o for m, o in zip(parts, offsets)])
    return verts, faces


# ----------------------------------------------------------------------------------------- writing


def _rgba8(colors, n: int, what: str) -> np.ndarray:
    """Colours (n, 3|4) float in [0, 1] or uint8 -> (n, 4) uint8."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise ValueError(f"{what} must have shape (N, 3) or (N, 4) with N = {n}, got {c.shape}")
    if c.dtype.kind == "f":
        if not np.all(np.isfinite(c)):
            raise ValueError(f"{what} contains NaN or inf values (shape {c.shape})")
        c = np.round(np.clip(c, 0.0, 1.0) * 255.0).astype(np.uint8)
    else:
        if c.min(initial=0) < 0 or c.max(initial=0) > 255:
            raise ValueError(f"integer {what} must lie in 0..255 (shape {c.shape})")
        c = c.astype(np.uint8)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((n, 1), 255, np.uint8)], axis=1)
    return c


def _trimesh_of(vertices, faces, vertex_colors=None, name: str = "mesh"):
    part = PartMesh(vertices=vertices, faces=faces, name=name)  # validates shapes, finiteness, indices
    if len(part.faces) == 0:
        raise ValueError(f"mesh {name!r} has no faces (faces shape {part.faces.shape})")
    mesh = trimesh.Trimesh(vertices=part.vertices, faces=part.faces, process=False)
    if vertex_colors is not None:
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=_rgba8(vertex_colors, len(part.vertices), "vertex_colors"))
    return mesh


def _check_write_suffix(path: PathLike, allowed) -> Path:
    p = Path(path)
    if p.suffix.lower() not in allowed:
        raise InputError(f"cannot write extension {p.suffix or '(none)'!r}; use one of {', '.join(sorted(allowed))}", p)
    return p


def write_mesh(path: PathLike, vertices: np.ndarray, faces: np.ndarray, vertex_colors: Optional[np.ndarray] = None) -> Path:
    """Write one triangle mesh atomically; the format follows the extension (PLY binary, OBJ, STL, OFF, GLB).

    vertices : (V, 3) float; faces : (F, 3) int; vertex_colors : (V, 3|4) float in [0, 1] or uint8.
    STL and OFF carry no colours (a warning is logged when colours are given).
    """
    p = _check_write_suffix(path, WRITE_SUFFIXES)
    suffix = p.suffix.lower()
    if suffix == ".glb":
        colors = None if vertex_colors is None else [vertex_colors]
        return write_scene_glb(p, [PartMesh(vertices=vertices, faces=faces, name=p.stem)], colors=colors)
    mesh = _trimesh_of(vertices, faces, vertex_colors, name=p.stem)
    if vertex_colors is not None and suffix in (".stl", ".off"):
        log.warning("%s: %s files carry no vertex colours; colours not written", p, suffix[1:].upper())
    with atomic_path(p) as tmp:
        if suffix == ".obj":
            # digits=12 so coordinates survive the text round trip to ~1e-12
            data = mesh.export(file_type="obj", include_normals=False, include_texture=False, digits=12)
            tmp.write_text(data, encoding="utf-8")
        else:
            mesh.export(str(tmp), file_type=suffix[1:])
    return p


def write_scene_glb(
    path: PathLike, parts: Sequence[PartMesh], colors: Optional[Sequence] = None, *, up_axis: str = "y",
    groups: Optional[Sequence[str]] = None,
) -> Path:
    """Write parts as a GLB scene with one named node per part (in order), atomically.

    parts : PartMesh list; node names are the part names (empty names become ``part_<i>``, repeated
    names get a ``_<k>`` suffix so that every node is unique); each mesh carries
    ``extras = {"part": name, "label": label}``.
    colors : None, or one colour per part: a (3,)/(4,) RGB(A) float in [0, 1] / uint8 colour for the
    whole part, written as the part's own PBR material (named after the node, not metallic), or a
    (V, 3|4) per-vertex array, written as vertex colours (COLOR_0).
    up_axis : "y" (default) writes glTF's frame, +Y up: the project's +Z becomes +Y and its -Y (the
    canonical front) +Z; "z" writes the project's frame unchanged (like the shared IKEA files).
    groups : None, or one group name per part: the part's node becomes a child of an (identity)
    node of that name, e.g. one node per object in a scene.
    Round-trips with :func:`read_mesh_parts` with the same ``up_axis`` (names, order, float32
    coordinates).
    """
    p = _check_write_suffix(path, {".glb"})
    rot = up_rotation(check_up_axis(up_axis, allow_auto=False)).T  # inverse rotation: Z-up -> file frame
    if not parts:
        raise ValueError("write_scene_glb needs at least one part (got 0)")
    if colors is not None and len(colors) != len(parts):
        raise ValueError(f"colors must have one entry per part: {len(parts)} parts, got {len(colors)}")
    if groups is not None and len(groups) != len(parts):
        raise ValueError(f"groups must have one entry per part: {len(parts)} parts, got {len(groups)}")
    scene = trimesh.Scene()
    used: Dict[str, int] = {}
    group_nodes: Dict[str, str] = {}
    for i, part in enumerate(parts):
        if not isinstance(part, PartMesh):
            raise TypeError(f"parts[{i}] must be a PartMesh, got {type(part).__name__}")
        name = part.name or f"part_{i}"
        if name in used:
            used[name] += 1
            new = f"{name}_{used[name]}"
            log.warning("%s: repeated part name %r written as %r", p, name, new)
            name = new
        used.setdefault(name, 0)
        c = None if colors is None or colors[i] is None else np.asarray(colors[i])
        mesh = _trimesh_of(part.vertices @ rot.T, part.faces, c if c is not None and c.ndim == 2 else None, name=name)
        if c is not None and c.ndim == 1:
            rgba = _rgba8(c[None, :], 1, f"colors[{i}]")[0]
            mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
                name=name, baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.8))
        mesh.metadata.update({"part": name, "label": part.label})
        parent = None
        if groups is not None:
            parent = group_nodes.get(groups[i])
            if parent is None:
                parent = groups[i] if groups[i] not in used else f"{groups[i]}_group"
                scene.graph.update(frame_from=scene.graph.base_frame, frame_to=parent, matrix=np.eye(4))
                group_nodes[groups[i]] = parent
                used.setdefault(parent, 0)
        scene.add_geometry(mesh, node_name=name, geom_name=name, parent_node_name=parent)
    with atomic_path(p) as tmp:
        data = scene.export(file_type="glb")
        tmp.write_bytes(data)
    return p
