"""The watertight variant: manifold3d's union of the parts is one closed, outward surface."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.export.watertight import watertight_union, write_watertight_mesh
from scan2cad_jrd.structures import PartMesh
from scan2cad_jrd.synth.furniture import generate
from scan2cad_jrd.testing.shapes import box_part


def test_overlapping_boxes_union_known_volume():
    a = box_part([1.0, 1.0, 1.0], [0, 0, 0], "a")
    b = box_part([1.0, 1.0, 1.0], [0.5, 0.5, 0.5], "b")  # overlaps a in a 0.5^3 cube
    w = watertight_union([a, b])
    mesh = trimesh.Trimesh(w.vertices, w.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(2.0 - 0.125, rel=1e-6)
    assert w.hull_parts == ()


@pytest.mark.parametrize("category,family", [("chair", "fourleg"), ("table", "pedestal"), ("cabinet", "doors")])
def test_generated_furniture_union_is_watertight(tmp_path, category, family):
    src = generate(category, family, 7)
    path, w = write_watertight_mesh(tmp_path / "w.ply", src.parts)
    mesh = trimesh.load(path, process=False, force="mesh")  # what a user gets from the file
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    parts = [trimesh.Trimesh(p.vertices, p.faces) for p in src.parts]
    total = sum(abs(p.volume) for p in parts)
    assert max(abs(p.volume) for p in parts) <= mesh.volume * (1 + 1e-5) and mesh.volume <= total * (1 + 1e-5)
    lo = np.concatenate([p.vertices for p in src.parts]).min(0)
    np.testing.assert_allclose(mesh.bounds[0], lo, atol=1e-5)  # float32 inside manifold3d


def test_open_part_is_replaced_by_its_hull_and_named(caplog):
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    open_part = PartMesh(box.vertices, box.faces[2:], "open_panel")  # two triangles missing
    with caplog.at_level(logging.WARNING):
        w = watertight_union([open_part, box_part([0.2, 0.2, 0.2], [2, 0, 0], "cube")])
    assert w.hull_parts == ("open_panel",) and "open_panel" in caplog.text
    mesh = trimesh.Trimesh(w.vertices, w.faces, process=False)
    assert mesh.is_watertight and mesh.volume == pytest.approx(1.0 + 0.008, rel=1e-5)
    with pytest.raises(ValueError, match="at least one part"):
        watertight_union([])
