"""Scan2CAD's own annotation format (``full_annotations.json``) for our results, and reading it.

Format facts, as Scan2CAD publishes them (README "Format of full_annotations.json",
``Routines/Script/example_annotation.json``, ``Annotation2Mesh.py``, ``EvaluateBenchmark.py`` of
github.com/skanti/Scan2CAD):

* the file is a JSON **list of scans**; a scan has ``id_scan``, ``trs`` (the transformation from
  scan space to world space), ``n_aligned_models`` and ``aligned_models``;
* a ``trs`` is ``{"translation": [tx, ty, tz], "rotation": [qw, qx, qy, qz], "scale": [sx, sy,
  sz]}`` and means the matrix ``T · R · S`` (scale first, then rotation, then translation);
* an aligned model has ``trs`` (CAD space to world space), ``bbox`` (the half-extents of the CAD
  model's bounding box in CAD space), ``center`` (that box's centre in CAD space), ``sym`` (one of
  ``__SYM_NONE``, ``__SYM_ROTATE_UP_2``, ``__SYM_ROTATE_UP_4``, ``__SYM_ROTATE_UP_INF``: rotational
  symmetry about the CAD model's up axis), ``id_cad`` and ``catid_cad`` (ShapeNet model and
  synset ids); Scan2CAD also stores hand-clicked ``keypoints_scan``/``keypoints_cad``, which we do
  not have and do not write (Scan2CAD's evaluation does not read them);
* CAD space is ShapeNet's: **+Y up** (the symmetry rotations of the benchmark turn about CAD +Y),
  and Scan2CAD's world is Y up too (ScanNet scans, Z up, carry a -90 degree rotation about X).

How our results map onto it:

* world = the scan frame turned to Y up by the same -90 degrees about X (``WORLD_FROM_SCAN``): the
  scan's ``trs`` is that rotation, unit scale, no translation. ``inv(M_scan) · M_cad`` is then the
  CAD model's placement in our scan frame (metres for metric scans).
* CAD space = the retrieved source's canonical frame in the database (Z up, front -Y, centred,
  unit diagonal) turned to Y up by the same rotation (front +Z, glTF's); the canonical meshes are
  exported once per source (:func:`write_cad_models`, ``cad/<id_cad>.obj`` with one group per part)
  so that ``trs`` places a file that exists.
* ``trs`` places the *undeformed* source so that its bounding box matches the deformed result's
  (9 degrees of freedom: the per-part deformation's change of the overall box becomes the
  anisotropic ``scale``); the exact deformed mesh is the object's ``mesh.obj``.
* ``catid_cad``: the ShapeNet synset of our category where there is one (:data:`SHAPENET_SYNSETS`),
  else the category name; ``sym`` is measured on the source (:func:`rotational_symmetry`).
"""
from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial.transform import Rotation

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.export.meshes import deform_source_parts, merge_clean, write_clean_mesh
from scan2cad_jrd.export.results import compose_similarity, decompose_similarity
from scan2cad_jrd.geometry.canonical import fit_normalization
from scan2cad_jrd.geometry.surface import point_mesh_distance, sample_surface
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.io.meshes import up_rotation
from scan2cad_jrd.structures import CADSource, PartMesh
from scan2cad_jrd.structures._checks import as_array

log = logging.getLogger(__name__)

SYM_NONE, SYM_UP_2, SYM_UP_4, SYM_UP_INF = "__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF"
#: Scan2CAD's symmetry tags, and the fold each stands for (0: any angle).
SYMMETRY_FOLD: Dict[str, int] = {SYM_NONE: 1, SYM_UP_2: 2, SYM_UP_4: 4, SYM_UP_INF: 0}

#: Our category -> ShapeNet synset id (the ids Scan2CAD's ``catid_cad`` uses).
SHAPENET_SYNSETS: Dict[str, str] = {
    "chair": "03001627", "table": "04379243", "cabinet": "02933112", "bookshelf": "02871439",
    "sofa": "04256520", "bench": "02828884", "bed": "02818832", "display": "03211117",
    "bathtub": "02808440", "trashbin": "02747177",
}

#: (3, 3) rotation, -90 degrees about X: our Z-up scan frame -> Scan2CAD's Y-up world; the same
#: rotation takes our canonical object frame to CAD space. (x, y, z) -> (x, z, -y).
WORLD_FROM_SCAN = up_rotation("y").T

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _rot4(r: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r
    return m


@dataclass(frozen=True)
class Trs:
    """A Scan2CAD ``trs``: ``T · R · S``. translation (3,), rotation_wxyz (4,) unit, scale (3,) > 0."""

    translation: np.ndarray
    rotation_wxyz: np.ndarray
    scale: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 ``T · R · S``."""
        return compose_similarity(self.translation, self.rotation_wxyz, self.scale)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> "Trs":
        """Decompose a ``T · R · S`` matrix (ValueError for shear or a reflection)."""
        p = decompose_similarity(matrix)
        return cls(p.translation, p.rotation_wxyz, p.scale)

    def to_json(self) -> Dict[str, List[float]]:
        return {"translation": [float(x) for x in self.translation],
                "rotation": [float(x) for x in self.rotation_wxyz], "scale": [float(x) for x in self.scale]}

    @classmethod
    def from_json(cls, d: Any, where: str) -> "Trs":
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: trs must be an object with translation, rotation, scale")
        try:
            t = as_array(f"{where}.translation", d["translation"], np.float64, (3,))
            q = as_array(f"{where}.rotation", d["rotation"], np.float64, (4,))
            s = as_array(f"{where}.scale", d["scale"], np.float64, (3,))
        except KeyError as e:
            raise ValueError(f"{where}: trs has no {e.args[0]!r}") from e
        n = float(np.linalg.norm(q))
        if not abs(n - 1.0) < 1e-3:
            raise ValueError(f"{where}.rotation must be a unit quaternion [w, x, y, z], norm {n:.6g}")
        if np.any(s <= 0):
            raise ValueError(f"{where}.scale must be positive, got {s.tolist()}")
        return cls(t, q / n, s)


@dataclass(frozen=True)
class AlignedModel:
    """One entry of ``aligned_models``: bbox (3,) half-extents and center (3,) in CAD space."""

    id_cad: str
    catid_cad: str
    sym: str
    trs: Trs
    bbox: np.ndarray
    center: np.ndarray

    def to_json(self) -> Dict[str, Any]:
        return {"trs": self.trs.to_json(), "bbox": [float(x) for x in self.bbox],
                "center": [float(x) for x in self.center], "sym": self.sym, "id_cad": self.id_cad,
                "catid_cad": self.catid_cad}

    def scan_from_centered_cad(self, scan_trs: Trs) -> np.ndarray:
        """(4, 4) ``inv(M_scan) · M_cad · C(-center)``: the box-centred CAD model in the scan frame
        (the pose Scan2CAD's benchmark compares)."""
        c = np.eye(4)
        c[:3, 3] = -self.center
        return np.linalg.inv(scan_trs.matrix) @ self.trs.matrix @ c


@dataclass(frozen=True)
class ScanAnnotation:
    """One scan of the file: id_scan, its ``trs`` (scan -> world) and its aligned models."""

    id_scan: str
    trs: Trs
    models: Tuple[AlignedModel, ...]

    def to_json(self) -> Dict[str, Any]:
        return {"id_scan": self.id_scan, "trs": self.trs.to_json(), "n_aligned_models": len(self.models),
                "aligned_models": [m.to_json() for m in self.models]}


def scan_trs() -> Trs:
    """The scan's ``trs`` for our scans: :data:`WORLD_FROM_SCAN`, unit scale, no translation."""
    return Trs.from_matrix(_rot4(WORLD_FROM_SCAN))


def catid_for(category: str) -> str:
    """ShapeNet synset id of ``category`` (:data:`SHAPENET_SYNSETS`), else the category itself."""
    return SHAPENET_SYNSETS.get(category, category)


def cad_file_name(id_cad: str) -> str:
    """The file name of a source's canonical mesh: ``<id_cad>.obj`` with characters other than
    ``[A-Za-z0-9._-]`` replaced by ``-`` (ids from folders hold slashes)."""
    return f"{_UNSAFE.sub('-', id_cad)}.obj"


def cad_parts(source: CADSource) -> List[PartMesh]:
    """The source's parts in CAD space (its canonical frame turned Y up)."""
    return [PartMesh(p.vertices @ WORLD_FROM_SCAN.T, p.faces, p.name, p.label) for p in source.parts]


def cad_box(source: CADSource) -> Tuple[np.ndarray, np.ndarray]:
    """``(center (3,), bbox half-extents (3,))`` of the source's bounding box in CAD space."""
    v = np.concatenate([p.vertices for p in cad_parts(source)])
    lo, hi = v.min(0), v.max(0)
    return (lo + hi) / 2.0, (hi - lo) / 2.0


def rotational_symmetry(source: CADSource, *, tolerance: float = 0.003, n_samples: int = 4000, seed: int = 0) -> str:
    """Scan2CAD's ``sym`` of a source, measured: surface samples turned about the vertical axis
    through the bounding-box centre must lie within ``tolerance`` (RMS, fraction of the box
    diagonal) of the surface (exact distance, Open3D). Tried in order: any angle (seven angles
    that are not multiples of 45 degrees, plus 90 and 180), 90 degrees, 180 degrees."""
    v, f, _ = source.merged_mesh()
    lo, hi = v.min(0), v.max(0)
    centre, diag = (lo + hi) / 2.0, float(np.linalg.norm(hi - lo))
    samples = sample_surface(v, f, n_samples, seed).points - centre

    def holds(deg: float) -> bool:
        turned = Rotation.from_euler("z", deg, degrees=True).apply(samples)  # canonical frame: Z up
        d = point_mesh_distance(turned, v - centre, f, n_threads=1)
        return float(np.sqrt(np.mean(d ** 2))) <= tolerance * diag

    if not holds(180.0):
        return SYM_NONE
    if not holds(90.0):
        return SYM_UP_2
    if all(holds(a) for a in (13.0, 29.0, 37.0, 61.0, 104.0, 151.0, 223.0)):
        return SYM_UP_INF
    return SYM_UP_4


def object_aligned_model(source: CADSource, world_from_object: np.ndarray, part_parameters: Optional[np.ndarray] = None,
                         *, sym: Optional[str] = None) -> AlignedModel:
    """The aligned-model entry of one object: ``source`` (canonical frame) deformed by
    ``part_parameters`` ((P, 6), default: undeformed) and placed by ``world_from_object`` ((4, 4)
    similarity, canonical -> scan frame). ``trs`` maps the undeformed source's CAD space onto the
    deformed result's bounding box in Scan2CAD's world (see the module docstring)."""
    w = as_array("world_from_object", world_from_object, np.float64, (4, 4))
    params = source.default_parameters() if part_parameters is None else \
        as_array("part_parameters", part_parameters, np.float64, (source.n_parts, 6))
    v = np.concatenate([p.vertices for p in source.parts])
    lo_s, hi_s = v.min(0), v.max(0)
    d = np.concatenate([p.vertices for p in deform_source_parts(source, params)])
    lo_d, hi_d = d.min(0), d.max(0)
    ext_s = hi_s - lo_s
    a = np.where(ext_s > 0, (hi_d - lo_d) / np.where(ext_s > 0, ext_s, 1.0), 1.0)
    fit = np.eye(4)  # canonical source box -> deformed box
    fit[:3, :3] = np.diag(a)
    fit[:3, 3] = (lo_d + hi_d) / 2.0 - a * (lo_s + hi_s) / 2.0
    q = _rot4(WORLD_FROM_SCAN)
    m_cad = q @ w @ fit @ q.T
    center, half = cad_box(source)
    return AlignedModel(id_cad=source.source_id, catid_cad=catid_for(source.category),
                        sym=rotational_symmetry(source) if sym is None else check_sym(sym),
                        trs=Trs.from_matrix(m_cad), bbox=half, center=center)


def check_sym(sym: str) -> str:
    if sym not in SYMMETRY_FOLD:
        raise ValueError(f"sym must be one of {', '.join(SYMMETRY_FOLD)}, got {sym!r}")
    return sym


def scan_annotation(id_scan: str, models: Sequence[AlignedModel]) -> ScanAnnotation:
    """One scan's entry with our scan ``trs`` (:func:`scan_trs`)."""
    return ScanAnnotation(id_scan=str(id_scan), trs=scan_trs(), models=tuple(models))


def truth_annotation(id_scan: str, objects: Sequence[Any]) -> ScanAnnotation:
    """Scan2CAD truth of a generated scene: ``objects`` have ``.source`` (a generated CADSource in the
    generator frame) and ``.world_from_object`` (generator frame -> scan frame), as
    :class:`scan2cad_jrd.synth.scenes.SceneObject` does. Each source is normalised the way the
    database normalises (bounding-box centre, unit diagonal) so ``id_cad`` names the same CAD space
    as a database built from the generator."""
    models = []
    for o in objects:
        canon, world_from_canonical = canonical_source(o.source)
        models.append(object_aligned_model(canon, np.asarray(o.world_from_object, np.float64) @ world_from_canonical))
    return scan_annotation(id_scan, models)


def canonical_source(source: CADSource) -> Tuple[CADSource, np.ndarray]:
    """``(source in its canonical frame, (4, 4) world_from_canonical)``: parts moved by the shared
    normalisation (:mod:`scan2cad_jrd.geometry.canonical`)."""
    norm = fit_normalization(np.concatenate([p.vertices for p in source.parts]))
    parts = [PartMesh(norm.apply(p.vertices), p.faces, p.name, p.label) for p in source.parts]
    canon = CADSource(source.source_id, parts, category=source.category, symmetry_plane=source.symmetry_plane,
                      meta=dict(source.meta))
    return canon, norm.world_from_canonical


def write_scan2cad(path: PathLike, scans: Sequence[ScanAnnotation]) -> Path:
    """Write ``scans`` as a Scan2CAD annotation file (a JSON list of scans), atomically."""
    return write_json_atomic(path, [s.to_json() for s in scans])


def read_scan2cad(path: PathLike) -> List[ScanAnnotation]:
    """Read a Scan2CAD annotation file (a list of scans, or one scan object). Raises InputError
    naming the file and the entry for anything malformed; unknown keys (keypoints, id_alignment)
    are ignored."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such Scan2CAD annotation file", p)
    try:
        doc = json.loads(p.read_text("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"not a JSON file ({e})", p) from e
    scans = [doc] if isinstance(doc, dict) else doc
    if not isinstance(scans, list):
        raise InputError(f"a Scan2CAD annotation file holds a list of scans, got {type(doc).__name__}", p)
    out = []
    for i, s in enumerate(scans):
        where = f"scan {i}"
        try:
            if not isinstance(s, dict) or "id_scan" not in s or "aligned_models" not in s:
                raise ValueError(f"{where}: needs id_scan and aligned_models")
            models = []
            for j, m in enumerate(s["aligned_models"]):
                w = f"{where} ({s['id_scan']}) model {j}"
                if not isinstance(m, dict):
                    raise ValueError(f"{w}: must be an object")
                missing = [k for k in ("trs", "id_cad", "catid_cad") if k not in m]
                if missing:
                    raise ValueError(f"{w}: missing {', '.join(missing)}")
                models.append(AlignedModel(
                    id_cad=str(m["id_cad"]), catid_cad=str(m["catid_cad"]), sym=check_sym(str(m.get("sym", SYM_NONE))),
                    trs=Trs.from_json(m["trs"], f"{w}.trs"),
                    bbox=as_array(f"{w}.bbox", m.get("bbox", [0.0, 0.0, 0.0]), np.float64, (3,)),
                    center=as_array(f"{w}.center", m.get("center", [0.0, 0.0, 0.0]), np.float64, (3,))))
            trs = Trs.from_json(s["trs"], f"{where}.trs") if "trs" in s else Trs.from_matrix(np.eye(4))
            out.append(ScanAnnotation(id_scan=str(s["id_scan"]), trs=trs, models=tuple(models)))
        except (ValueError, TypeError) as e:
            raise InputError(str(e), p) from e
    return out


def write_cad_models(folder: PathLike, sources: Sequence[CADSource]) -> Dict[str, Path]:
    """Write each source's canonical mesh in CAD space once: ``folder/<cad_file_name(id)>``, an OBJ
    with one object/group per part (cleaned like the exported meshes). Returns id_cad -> path."""
    folder = Path(folder)
    out: Dict[str, Path] = {}
    for s in sources:
        if s.source_id in out:
            continue
        parts = cad_parts(s)
        out[s.source_id] = write_clean_mesh(folder / cad_file_name(s.source_id), merge_clean(parts),
                                            part_names=[p.name for p in parts])
    return out
