"""GLB deliverables in glTF's own frame: one object's parts, and a scan's scene with every object.

glTF 2.0 is +Y up, metres, front +Z. The project's world and object frames are Z up (front -Y), so
every GLB written here is rotated by :func:`scan2cad_jrd.io.meshes.write_scene_glb` with
``up_axis="y"``: x stays x, glTF +Y is the project's +Z and glTF +Z the project's -Y. Blender,
three.js and model-viewer then show the furniture standing. Coordinates are written in the units
of the meshes given (the scan's units; metres for metric scans).

* one node per part, named after the part; the mesh's ``extras`` hold ``{"part", "label"}``;
* one PBR material per part, coloured by the part's semantic label (:func:`label_color`: the
  generator's labels have fixed colours, any other label a stable hashed one), so every leg of
  every chair in a scene has the same colour;
* the scene GLB nests each object's part nodes under one node per object.
"""
from __future__ import annotations

import colorsys
import re
import zlib
from pathlib import Path
from typing import Dict, Sequence, Tuple

import numpy as np

from scan2cad_jrd.errors import PathLike
from scan2cad_jrd.io.meshes import write_scene_glb
from scan2cad_jrd.structures import PartMesh

#: Fixed colours (RGB in [0, 1]) of the generator's part labels (scan2cad_jrd.synth.furniture.LABELS).
LABEL_COLORS: Dict[str, Tuple[float, float, float]] = {
    "seat": (0.86, 0.42, 0.25), "back": (0.27, 0.51, 0.80), "leg": (0.42, 0.30, 0.20),
    "arm": (0.55, 0.72, 0.33), "stretcher": (0.62, 0.48, 0.35), "base": (0.35, 0.35, 0.38),
    "wheel": (0.15, 0.15, 0.15), "pedestal": (0.45, 0.45, 0.50), "top": (0.80, 0.62, 0.38),
    "apron": (0.68, 0.52, 0.33), "shelf": (0.85, 0.75, 0.35), "side": (0.58, 0.66, 0.74),
    "panel": (0.70, 0.70, 0.66), "door": (0.40, 0.65, 0.60), "drawer": (0.78, 0.47, 0.60),
    "handle": (0.75, 0.75, 0.78), "plinth": (0.30, 0.28, 0.26),
}

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def label_color(label: str) -> np.ndarray:
    """(3,) float64 RGB in [0, 1] of a semantic label: fixed for the generator's labels, else a
    hue from the label's CRC-32 (the same on every run and machine)."""
    if label in LABEL_COLORS:
        return np.array(LABEL_COLORS[label], np.float64)
    hue = (zlib.crc32(str(label).encode("utf-8")) % 360) / 360.0
    return np.array(colorsys.hsv_to_rgb(hue, 0.55, 0.85), np.float64)


def label_colors(labels: Sequence[str]) -> np.ndarray:
    """(n, 3) float64 colours of ``labels`` (:func:`label_color` each)."""
    return np.array([label_color(lab) for lab in labels], np.float64).reshape(len(labels), 3)


def node_name(*pieces: object) -> str:
    """``<a>_<b>_<c>`` with characters other than ``[A-Za-z0-9._-]`` replaced by ``-``."""
    return "_".join(_UNSAFE.sub("-", str(p)) for p in pieces)


def write_object_glb(path: PathLike, parts: Sequence[PartMesh]) -> Path:
    """One object's parts (project frame, Z up) as a glTF-frame GLB: a node and a label-coloured
    material per part, node named after the part."""
    if not parts:
        raise ValueError("write_object_glb needs at least one part (got 0)")
    return write_scene_glb(path, list(parts), colors=list(label_colors([p.label for p in parts])), up_axis="y")


def write_scene_objects_glb(path: PathLike, objects: Sequence[Tuple[object, str, Sequence[PartMesh]]]) -> Path:
    """A scan's scene as a glTF-frame GLB: ``objects`` = ``(instance, source_id, parts)`` with the
    parts placed in the scan frame. Each object is a node ``<instance>_<source>`` holding its part
    nodes ``<instance>_<source>_<part>``; materials coloured by label."""
    nodes, groups = [], []
    for instance, source_id, parts in objects:
        group = node_name(instance, source_id)
        for i, p in enumerate(parts):
            nodes.append(PartMesh(vertices=p.vertices, faces=p.faces, label=p.label,
                                  name=node_name(instance, source_id, p.name or f"part{i}")))
            groups.append(group)
    if not nodes:
        raise ValueError("write_scene_objects_glb needs at least one object with parts (got 0)")
    return write_scene_glb(path, nodes, colors=list(label_colors([n.label for n in nodes])), up_axis="y",
                           groups=groups)
