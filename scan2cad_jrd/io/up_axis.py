"""Which way is up in a mesh file: the file's convention, the model's geometry, a collection's vote.

The project's frame is Z up. Files come either Z up (most CAD tools, the shared IKEA set) or Y up
(glTF's rule, OBJ from Maya/ShapeNet/PartNet, the shared Poly Haven set); the extension is only a
hint: the shared IKEA files are ``.glb`` but Z up. Only these two conventions are considered
(``"y"`` means +Y up, rotated to +Z by :func:`scan2cad_jrd.io.meshes.up_rotation`).

**The rule** (:func:`upright_evidence`, then :func:`decide_up_axis`): for each candidate up axis
``u`` in ``("z", "y")`` the model is turned so that ``u`` points up and three cues are tried in
order; the first that decides wins.

1. ``ground``: the model rests on the plane ``u = 0`` (its lowest point along ``u`` lies within
   ``ground_tolerance`` of the bounding-box diagonal from 0) and not on the other candidate's zero
   plane. Asset libraries (Poly Haven, Sketchfab, the furniture generator) author models standing
   on the ground plane at the origin.
2. ``view``: a grid of ``grid`` × ``grid`` vertical rays over the footprint, cast from above and from
   below; ``cover(u)`` is the fraction of rays whose first hit is a horizontal face (normal within
   ``flat_degrees`` of ``u``), averaged over both directions. Upright furniture shows its tops,
   seats, shelves and their undersides across the footprint; lying on its side it shows leg sides
   and edges. Decides when ``|cover(z) - cover(y)| >= view_margin``.
3. ``height``: storage furniture (cabinets, shelves, wardrobes) stands taller than it is deep: the
   candidate along which the model is at least ``height_ratio`` times longer than along the other
   wins. (Boxes look the same from the top and the front, so ``view`` ties on them.)

When no cue decides, the file convention is used (:func:`convention_up_axis`: +Y for ``.glb`` /
``.gltf``, +Z otherwise). A folder of models is one collection with one convention:
:func:`collection_up_axis` takes the majority of the files' decided cues, and the files whose own
evidence disagrees are named in a warning. Measured on the shared sets (``tests/io/test_up_axis.py``):
the per-file rule reads all 6 Poly Haven models upright (ground cue) and 36 of the 39 IKEA models
(the other three: a cube-shaped open carcass, a low open shelf unit and a cabinet with both doors
swung open); the collection vote reads all 39 upright.

:func:`lies_on_its_side` tells whether reading a model with a given axis contradicts a decided
geometric cue; the readers and the database build warn then.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import PathLike
from scan2cad_jrd.structures._checks import as_array

log = logging.getLogger(__name__)

#: The up-axis conventions a file may use ("z": +Z up, "y": +Y up).
UP_AXES: Tuple[str, ...] = ("z", "y")
#: ``--up`` values: a convention, or "auto" (decided from the geometry).
UP_CHOICES: Tuple[str, ...] = ("auto", "z", "y")
GLTF_SUFFIXES = frozenset({".glb", ".gltf"})

# Rows map file coordinates to "candidate up is +Z" coordinates (same as io.meshes.up_rotation).
_TO_Z_UP = {"z": np.eye(3), "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])}
_AXIS_INDEX = {"z": 2, "y": 1}


@dataclass(frozen=True)
class UpAxisConfig:
    """Settings of the up-axis rule (see the module docstring).

    ground_tolerance : lowest point within this fraction of the diagonal from 0 = resting on the plane.
    grid : rays per footprint side; flat_degrees : how close to the axis a face normal counts as
    horizontal; view_margin : cover difference that decides; height_ratio : extent ratio that decides.
    """

    ground_tolerance: float = 0.005
    grid: int = 48
    flat_degrees: float = 15.0
    view_margin: float = 0.2
    height_ratio: float = 1.15

    def __post_init__(self) -> None:
        if not 0 <= self.ground_tolerance < 0.5:
            raise ValueError(f"ground_tolerance must be in [0, 0.5), got {self.ground_tolerance}")
        if self.grid < 2:
            raise ValueError(f"grid must be >= 2, got {self.grid}")
        if not 0 < self.flat_degrees < 90:
            raise ValueError(f"flat_degrees must be in (0, 90), got {self.flat_degrees}")
        if not 0 < self.view_margin <= 1:
            raise ValueError(f"view_margin must be in (0, 1], got {self.view_margin}")
        if not self.height_ratio > 1:
            raise ValueError(f"height_ratio must be > 1, got {self.height_ratio}")


@dataclass(frozen=True)
class UpEvidence:
    """What a model's geometry says about its up axis.

    axis : "z", "y", or None when no cue decides; cue : "ground", "view", "height" or "none";
    rests : candidate -> resting on its zero plane; cover : candidate -> fraction of footprint rays
    that see a horizontal face; extent : candidate -> model extent along it (file units).
    """

    axis: Optional[str]
    cue: str
    rests: Mapping[str, bool]
    cover: Mapping[str, float]
    extent: Mapping[str, float]

    def describe(self) -> str:
        """One line with the deciding cue and the figures, for logs and reports."""
        cov = ", ".join(f"{a}: {self.cover[a]:.2f}" for a in UP_AXES)
        ext = ", ".join(f"{a}: {self.extent[a]:.3g}" for a in UP_AXES)
        rests = [a for a in UP_AXES if self.rests[a]]
        verdict = f"+{self.axis.upper()} up by the {self.cue} cue" if self.axis else "undecided"
        return (f"{verdict} (rests on {'/'.join(f'{a}=0' for a in rests) or 'no zero plane'}; "
                f"horizontal cover {cov}; extent {ext})")


def check_up_axis(up_axis: str, *, allow_auto: bool = True) -> str:
    """``up_axis`` if it is a known choice, else ValueError naming the choices."""
    choices = UP_CHOICES if allow_auto else UP_AXES
    if up_axis not in choices:
        raise ValueError(f"up_axis must be one of {', '.join(choices)}, got {up_axis!r}")
    return up_axis


def convention_up_axis(path: PathLike) -> str:
    """The up axis a file's format prescribes: "y" for glTF (``.glb``/``.gltf``), else "z"."""
    return "y" if Path(path).suffix.lower() in GLTF_SUFFIXES else "z"


def _horizontal_cover(scene, o3d, lo: np.ndarray, hi: np.ndarray, config: UpAxisConfig) -> float:
    """Fraction of a grid of vertical rays (from above and from below) whose first hit is a face
    with a normal within ``flat_degrees`` of Z. ``scene`` holds the mesh turned candidate-up."""
    g = config.grid
    xs = lo[0] + (np.arange(g) + 0.5) / g * (hi[0] - lo[0])
    ys = lo[1] + (np.arange(g) + 0.5) / g * (hi[1] - lo[1])
    gx, gy = np.meshgrid(xs, ys)
    n = gx.size
    pad = 1.0 + float(hi[2] - lo[2])
    rays = np.zeros((2 * n, 6), np.float32)
    rays[:, 0], rays[:, 1] = np.tile(gx.ravel(), 2), np.tile(gy.ravel(), 2)
    rays[:n, 2], rays[:n, 5] = hi[2] + pad, -1.0  # from above, looking down
    rays[n:, 2], rays[n:, 5] = lo[2] - pad, 1.0  # from below, looking up
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
    hit = np.isfinite(ans["t_hit"].numpy())
    nz = np.abs(ans["primitive_normals"].numpy()[:, 2])
    return float(np.mean(hit & (nz >= np.cos(np.radians(config.flat_degrees)))))


def upright_evidence(vertices: np.ndarray, faces: np.ndarray, config: UpAxisConfig = UpAxisConfig()) -> UpEvidence:
    """The up-axis cues of a mesh in its file frame (see the module docstring).

    vertices : (V, 3) float, faces : (F, 3) int, F >= 1. Raises ValueError for an empty or flat mesh.
    """
    v = as_array("vertices", vertices, np.float64, (None, 3))
    f = as_array("faces", faces, np.int64, (None, 3))
    if len(f) == 0:
        raise ValueError("upright_evidence needs at least one face (faces shape (0, 3))")
    lo, hi = v.min(0), v.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if diag <= 0:
        raise ValueError("upright_evidence needs a mesh with a non-zero extent")
    o3d = open3d()
    rests: Dict[str, bool] = {}
    cover: Dict[str, float] = {}
    extent: Dict[str, float] = {}
    for axis in UP_AXES:
        k = _AXIS_INDEX[axis]
        rests[axis] = bool(abs(lo[k]) <= config.ground_tolerance * diag and hi[k] > config.ground_tolerance * diag)
        extent[axis] = float(hi[k] - lo[k])
        turned = v @ _TO_Z_UP[axis].T
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(turned.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        cover[axis] = _horizontal_cover(scene, o3d, turned.min(0), turned.max(0), config)
    axis: Optional[str] = None
    cue = "none"
    if rests["z"] != rests["y"]:
        axis, cue = ("z" if rests["z"] else "y"), "ground"
    elif abs(cover["z"] - cover["y"]) >= config.view_margin:
        axis, cue = ("z" if cover["z"] > cover["y"] else "y"), "view"
    elif max(extent.values()) >= config.height_ratio * max(min(extent.values()), 1e-12 * diag):
        axis, cue = max(UP_AXES, key=lambda a: extent[a]), "height"
    return UpEvidence(axis=axis, cue=cue, rests=rests, cover=cover, extent=extent)


def decide_up_axis(evidence: UpEvidence, prior: str) -> str:
    """The evidence's axis, or ``prior`` (a file convention) when no cue decides."""
    check_up_axis(prior, allow_auto=False)
    return evidence.axis or prior


def collection_up_axis(evidence: Mapping[str, UpEvidence], prior: str) -> Tuple[str, Tuple[str, ...]]:
    """One up axis for a collection of models (one authoring convention per folder).

    evidence : model name -> its evidence. Returns ``(axis, dissenters)``: the majority of the decided
    models (``prior`` on a tie or when none decided) and the names whose own evidence says otherwise.
    """
    check_up_axis(prior, allow_auto=False)
    votes = Counter(e.axis for e in evidence.values() if e.axis is not None)
    axis = prior
    if votes and votes.most_common(1)[0][1] > sum(votes.values()) / 2:
        axis = votes.most_common(1)[0][0]
    dissenters = tuple(name for name, e in evidence.items() if e.axis is not None and e.axis != axis)
    return axis, dissenters


def lies_on_its_side(evidence: UpEvidence, up_axis: str) -> bool:
    """Whether reading the model with ``up_axis`` contradicts a decided geometric cue."""
    check_up_axis(up_axis, allow_auto=False)
    return evidence.axis is not None and evidence.axis != up_axis


def warn_if_on_its_side(name: str, evidence: UpEvidence, up_axis: str) -> bool:
    """Log a warning (and return True) when ``up_axis`` would lay the model on its side."""
    if not lies_on_its_side(evidence, up_axis):
        return False
    log.warning("%s: read with +%s up it would lie on its side: its geometry says %s; pass --up %s "
                "(or --up auto) if that is right", name, up_axis.upper(), evidence.describe(), evidence.axis)
    return True


def evidence_summary(evidence: Sequence[UpEvidence]) -> Dict[str, int]:
    """Counts of ``"<axis> by <cue>"`` over many models (for build reports)."""
    return dict(Counter(f"{e.axis or 'undecided'} by {e.cue}" for e in evidence))
