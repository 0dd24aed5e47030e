"""From raw part meshes to a database source: cleaning, segmentation, normalisation, boxes,
samples, contacts, projection and symmetry.

Order: drop empty/zero-area parts -> split single meshes into components (small ones merged) ->
drop far parts -> merge down to ``max_parts`` -> normalise the whole model -> part boxes (minimum
thickness) -> surface samples -> contact graph + projection -> mirror symmetry. Every change is
logged and kept in the record's ``decisions``; an unusable model raises InputError with the reason.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from typing import Dict, List, Optional

import numpy as np

from scan2cad_jrd.database.contacts import contact_constraints, find_contacts, nullspace_projection
from scan2cad_jrd.database.geometry import part_areas, part_boxes, sample_parts
from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.proximity import box_gaps, boxes_within, make_probes, part_bounds
from scan2cad_jrd.database.record import SourceRecord
from scan2cad_jrd.database.segment import merge_small_and_excess, segment_mesh, submesh
from scan2cad_jrd.database.symmetry import check_x_symmetry
from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.geometry.canonical import fit_normalization
from scan2cad_jrd.structures.cad_source import CADSource, PartMesh
from scan2cad_jrd.structures.source_batch import SourceGeometry

log = logging.getLogger(__name__)


def model_seed(seed: int, model_id: str) -> int:
    """A 63-bit seed from the base ``seed`` and the model's id (independent of the model's order)."""
    h = hashlib.sha256(f"{int(seed)}:{model_id}".encode("utf-8")).digest()
    return int.from_bytes(h[:8], "little") >> 1


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"meta value of type {type(obj).__name__} is not JSON-serialisable")


def jsonable(meta: Dict) -> Dict:
    """``meta`` with numpy scalars/arrays and paths turned into JSON types (TypeError for anything else)."""
    return json.loads(json.dumps(meta, default=_json_default))


class _Decisions:
    """Collects the changes made to one model and logs each as it happens."""

    def __init__(self, model_id: str):
        self.model_id = model_id
        self.items: List[str] = []

    def note(self, msg: str, level: int = logging.INFO) -> None:
        self.items.append(msg)
        log.log(level, "%s: %s", self.model_id, msg)


def _clean(parts: List[PartMesh], notes: _Decisions) -> List[PartMesh]:
    """Drop parts without faces or area; strip vertices no face uses."""
    kept = []
    areas = part_areas(parts)
    for m, a in zip(parts, areas):
        if len(m.faces) == 0:
            notes.note(f"dropped part {m.name!r}: no faces", logging.WARNING)
        elif not a > 0:
            notes.note(f"dropped part {m.name!r}: zero surface area (degenerate)", logging.WARNING)
        elif len(np.unique(m.faces)) < len(m.vertices):  # unreferenced vertices would widen the box
            kept.append(submesh(m, np.ones(len(m.faces), bool), m.name))
        else:
            kept.append(m)
    return kept


def _drop_far(parts: List[PartMesh], limit: float, notes: _Decisions) -> List[PartMesh]:
    """Drop parts whose box is farther than ``limit`` from every other part's box (a lower bound of
    the surface distance, so a part inside another's box is never far); keeps at least the largest.

    Only the box pairs within ``limit`` on every axis (sort and sweep) are measured, not all pairs.
    """
    lo, hi = part_bounds(parts)
    pairs = boxes_within(lo, hi, limit)
    sep = np.maximum(lo[pairs[:, 0]] - hi[pairs[:, 1]], lo[pairs[:, 1]] - hi[pairs[:, 0]])
    close = pairs[np.linalg.norm(np.clip(sep, 0.0, None), axis=1) <= limit]
    far = np.ones(len(parts), bool)
    far[close.reshape(-1)] = False
    if far.all():
        far[np.argmax(part_areas(parts))] = False
    rows = np.flatnonzero(far)
    gaps = box_gaps(lo, hi, rows)
    gaps[np.arange(len(rows)), rows] = np.inf
    for i, nearest in zip(rows, gaps.min(axis=1) if len(rows) else []):
        notes.note(f"dropped part {parts[i].name!r}: {nearest:.4g} from every other part (limit {limit:.4g})",
                   logging.WARNING)
    return [m for m, f in zip(parts, far) if not f]


def prepare_source(
    parts: List[PartMesh],
    *,
    source_id: str,
    category: str = "unknown",
    config: IngestConfig = IngestConfig(),
    meta: Optional[Dict] = None,
    stated_symmetry: Optional[np.ndarray] = None,
    path: Optional[PathLike] = None,
) -> SourceRecord:
    """Turn ``parts`` (in the model's Z-up frame) into a :class:`SourceRecord`.

    stated_symmetry : (4,) plane the origin states (e.g. the generator's), kept in ``meta`` and
        compared with the measured one.
    Raises InputError (naming ``path``) when nothing usable is left.
    """
    notes = _Decisions(source_id)
    seed = model_seed(config.seed, source_id)
    parts = _clean(list(parts), notes)
    if not parts:
        raise InputError("no usable faces (every part empty or degenerate)", path)

    if config.split == "always" or (config.split == "auto" and len(parts) == 1):
        before = len(parts)
        parts = [q for m in parts for q in segment_mesh(m, config.segment, seed=seed)]
        if len(parts) != before:
            notes.note(f"segmented {before} mesh(es) into {len(parts)} parts (connected components, small ones merged)")

    lo = np.min([m.vertices.min(0) for m in parts], axis=0)
    hi = np.max([m.vertices.max(0) for m in parts], axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        raise InputError("all vertices coincide (zero-size model)", path)

    if len(parts) > 1 and config.far_part_distance is not None:
        parts = _drop_far(parts, config.far_part_distance * diag, notes)
    if len(parts) > config.max_parts:
        before = len(parts)
        parts = merge_small_and_excess(parts, min_area_fraction=0.0, min_volume_fraction=0.0,
                                       max_parts=config.max_parts, seed=seed)
        notes.note(f"merged {before} parts into {len(parts)} (max_parts={config.max_parts}, smallest into nearest)")

    vertices = np.concatenate([m.vertices for m in parts])
    if config.normalization == "unit_diagonal":
        norm = fit_normalization(vertices)
        parts = [PartMesh(norm.apply(m.vertices), m.faces, m.name, m.label) for m in parts]
        center, scale = norm.center, norm.scale
    else:
        center, scale = np.zeros(3), 1.0
    vertices = np.concatenate([m.vertices for m in parts])
    lo, hi = vertices.min(0), vertices.max(0)
    size = float(np.linalg.norm(hi - lo))

    boxes = part_boxes(parts, min_half_extent=0.5 * config.min_thickness * size)
    for i in np.flatnonzero(boxes.thickened):
        notes.note(f"part {parts[i].name!r}: box thinner than {config.min_thickness:g} of the diagonal, thickened")

    samples = sample_parts(parts, config.n_samples, min_per_part=config.min_samples_per_part, seed=seed)
    probes = make_probes(parts, n_samples=config.n_contact_probes, min_per_part=32, seed=seed + 1)
    contacts = find_contacts(parts, probes, tolerance=config.contact_tolerance * size)
    a_mat = contact_constraints(contacts.pairs, contacts.points, boxes.centers, boxes.half_extents)
    proj = nullspace_projection(a_mat, 6 * len(parts))

    x0 = 0.5 * float(lo[0] + hi[0])
    offs = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    faces = np.concatenate([m.faces + o for m, o in zip(parts, offs)])
    sym = check_x_symmetry(vertices, faces, samples.points, tolerance=config.symmetry_tolerance * size, x0=x0)

    meta_out = jsonable(dict(meta or {}))
    meta_out.update({
        "normalization": {"mode": config.normalization, "center": [float(c) for c in center], "scale": float(scale)},
        "symmetry_rms": sym.rms,
        "contact_gaps": [float(g) for g in contacts.gaps],
        "decisions": list(notes.items),
    })
    if stated_symmetry is not None:
        n = np.asarray(stated_symmetry, np.float64)
        stated = np.append(n[:3], (n[3] - n[:3] @ center) / scale)
        meta_out["stated_symmetry_plane"] = [float(v) for v in stated]
        if sym.plane is None:
            notes.note(f"stated symmetric, but the mirror RMS is {sym.rms:.3g}; stored as not symmetric",
                       logging.WARNING)
            meta_out["decisions"] = list(notes.items)

    source = CADSource(
        source_id=source_id,
        parts=parts,
        category=category,
        box_centers=boxes.centers,
        box_half_extents=boxes.half_extents,
        contacts=contacts.pairs,
        contact_points=contacts.points,
        symmetry_plane=sym.plane,
        meta=meta_out,
    )
    geometry = SourceGeometry(
        samples=samples.points,
        sample_part=samples.part,
        default_params=np.concatenate([boxes.centers, boxes.half_extents], axis=1),
        projection=proj,
        symmetry_plane=sym.plane,
        contacts=contacts.pairs,
    )
    return SourceRecord(source, geometry, samples.face, list(notes.items))
