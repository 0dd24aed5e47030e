"""Box-built CAD sources for tests (fixed geometry, no randomness): a 6-part chair and a 3-part table."""
from __future__ import annotations

from typing import List

import numpy as np
import trimesh

from scan2cad_jrd.structures import CADSource, PartMesh


def box_part(extents, center, name: str, label: str = "") -> PartMesh:
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(center)
    return PartMesh(np.asarray(b.vertices), np.asarray(b.faces), name, label or name.rstrip("0123456789"))


def box_chair_parts(seat_z: float = 0.5, leg: float = 0.06) -> List[PartMesh]:
    """Seat slab on four legs with a back: 6 parts, mirror-symmetric across x = 0, legs and back
    touching the seat exactly (leg tops in the seat's underside, back on its top)."""
    parts = [box_part([0.9, 0.8, 0.08], [0, 0, seat_z + 0.04], "seat")]
    for i, (x, y) in enumerate([(-0.4, -0.35), (0.4, -0.35), (-0.4, 0.35), (0.4, 0.35)]):
        parts.append(box_part([leg, leg, seat_z], [x, y, seat_z / 2], f"leg{i}"))
    parts.append(box_part([0.9, 0.06, 0.6], [0, 0.37, seat_z + 0.08 + 0.3], "back"))
    return parts


def box_source(source_id: str = "table_01") -> CADSource:
    """A 'table': a top slab and two legs, as trimesh boxes, standing on z = 0."""
    top = trimesh.creation.box(extents=[0.8, 0.5, 0.05])
    top.apply_translation([0, 0, 0.425])
    legs = []
    for x in (-0.35, 0.35):
        leg = trimesh.creation.box(extents=[0.05, 0.4, 0.4])
        leg.apply_translation([x, 0, 0.2])
        legs.append(leg)
    parts = [PartMesh(m.vertices, m.faces, name=n, label=lab)
             for m, n, lab in ((top, "00_top", "top"), (legs[0], "01_leg", "leg"), (legs[1], "02_leg", "leg"))]
    return CADSource(source_id, parts, category="table")
