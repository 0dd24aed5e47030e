"""Reading a PartNet model folder: the ``result.json`` hierarchy and its OBJ files.

``result.json`` is a list of root nodes; a node has ``id``, ``name`` (semantic label, e.g.
"chair_back"), ``text``, and either ``children`` or ``objs`` (names of OBJ files in the model's
``objs/`` or ``textured_objs/`` folder; some files also list ``objs`` on inner nodes). A part is a
leaf, or, with ``depth``, a node at that depth with all its descendants' OBJs merged (leaves above
that depth stay parts).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.io.meshes import read_mesh_parts
from scan2cad_jrd.structures.cad_source import PartMesh


def _subtree_objs(node: Dict) -> List[str]:
    """OBJ names of ``node`` and all its descendants, first occurrence order."""
    out: List[str] = []
    stack = [node]
    while stack:
        n = stack.pop()
        for o in n.get("objs", []) or []:
            if o not in out:
                out.append(str(o))
        stack.extend(reversed(n.get("children", []) or []))
    return out


def partnet_parts(hierarchy: List[Dict], depth: Optional[int] = None) -> List[Tuple[str, str, List[str]]]:
    """The parts of a PartNet hierarchy as ``(name, label, obj names)`` in depth-first order.

    depth : None for the leaves, else the nodes at that depth (root = 0) plus shallower leaves.
    """
    if not isinstance(hierarchy, list):
        hierarchy = [hierarchy]
    parts: List[Tuple[str, str, List[str]]] = []
    stack = [(n, 0) for n in reversed(hierarchy)]
    while stack:
        node, level = stack.pop()
        if not isinstance(node, dict):
            raise ValueError(f"hierarchy node must be an object, got {type(node).__name__}")
        children = node.get("children", []) or []
        if not children or (depth is not None and level >= depth):
            label = str(node.get("name", "part"))
            objs = _subtree_objs(node)
            if objs:
                parts.append((f"{label}_{node.get('id', len(parts))}", label, objs))
            continue
        stack.extend((c, level + 1) for c in reversed(children))
    return parts


def read_partnet_model(
    model_dir: PathLike, *, depth: Optional[int] = None, up_axis: str = "y", units_scale: float = 1.0
) -> List[PartMesh]:
    """Read a PartNet model folder as labelled parts (one per leaf, or per node at ``depth``).

    Raises InputError naming the file for a missing/corrupt ``result.json``, a missing OBJ or no parts.
    """
    d = Path(model_dir)
    rj = d / "result.json"
    if not rj.is_file():
        raise InputError("PartNet model folder has no result.json", d)
    try:
        hierarchy = json.loads(rj.read_text("utf-8"))
        specs = partnet_parts(hierarchy, depth)
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"corrupt PartNet hierarchy ({e})", rj) from e
    if not specs:
        raise InputError("PartNet hierarchy names no OBJ files", rj)
    folders = [d / "objs", d / "textured_objs"]
    out: List[PartMesh] = []
    for name, label, objs in specs:
        verts, faces, off = [], [], 0
        for o in objs:
            f = next((fd / f"{o}.obj" for fd in folders if (fd / f"{o}.obj").is_file()), None)
            if f is None:
                raise InputError(f"part {name!r} names OBJ {o!r}, found in neither objs/ nor textured_objs/", rj)
            for m in read_mesh_parts(f, up_axis=up_axis, units_scale=units_scale):
                verts.append(m.vertices)
                faces.append(m.faces + off)
                off += len(m.vertices)
        out.append(PartMesh(np.concatenate(verts), np.concatenate(faces), name, label))
    return out
