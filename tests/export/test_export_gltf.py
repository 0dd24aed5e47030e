"""GLB deliverables in glTF's frame: an exported chair stands upright for a glTF viewer (+Y up),
one node and one label-coloured material per part, and a scene with a node per object."""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from scan2cad_jrd.export.gltf import LABEL_COLORS, label_color, write_object_glb
from scan2cad_jrd.export.meshes import deform_source_parts, export_object_meshes, write_scene
from scan2cad_jrd.export.results import compose_similarity
from scan2cad_jrd.io.meshes import read_mesh_parts
from scan2cad_jrd.synth.furniture import generate


def _gltf_json(path):
    data = path.read_bytes()
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + length])


def _by_label(scene):
    """label -> list of (N, 3) vertex arrays in the file's own (glTF) coordinates."""
    out = {}
    for node in scene.graph.nodes_geometry:
        matrix, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        out.setdefault(geom.metadata["label"], []).append(trimesh.transform_points(geom.vertices, matrix))
    return out


@pytest.fixture(scope="module")
def chair():
    return generate("chair", "fourleg", 3)  # Z up, standing on z = 0, front -Y


def test_exported_chair_stands_upright_in_gltf(tmp_path, chair):
    place = compose_similarity([2.0, -1.0, 0.0], [1, 0, 0, 0], 1.0)  # moved on the floor, not turned
    om = export_object_meshes(tmp_path / "obj", chair, chair.default_parameters(), place)
    scene = trimesh.load(om.glb, force="scene")  # trimesh applies no axis conversion: raw glTF axes
    parts = _by_label(scene)
    legs = np.concatenate(parts["leg"])
    seat = np.concatenate(parts["seat"])
    back = np.concatenate(parts["back"])
    everything = np.concatenate([np.concatenate(v) for v in parts.values()])
    # glTF +Y is up: the legs reach the floor (min Y, at the scan's z = 0), the seat is above them
    assert legs[:, 1].min() == pytest.approx(everything[:, 1].min(), abs=1e-6)
    assert everything[:, 1].min() == pytest.approx(0.0, abs=1e-6)
    seat_to_floor = np.array([legs[:, 0].mean(), legs[:, 1].min(), legs[:, 2].mean()]) - seat.mean(0)
    assert seat_to_floor @ np.array([0.0, -1.0, 0.0]) / np.linalg.norm(seat_to_floor) > 0.95
    assert back[:, 1].max() == pytest.approx(everything[:, 1].max(), abs=1e-6)  # the back is the top
    # glTF +Z is the front: the back rest (canonical +Y) sits at -Z of the seat; x stays x
    assert back[:, 2].mean() < seat[:, 2].mean()
    assert everything[:, 0].mean() == pytest.approx(2.0 + np.concatenate([p.vertices for p in chair.parts])[:, 0].mean(), abs=1e-6)
    assert everything[:, 2].mean() == pytest.approx(1.0 - np.concatenate([p.vertices for p in chair.parts])[:, 1].mean(), abs=1e-6)


def test_a_node_and_a_label_coloured_material_per_part(tmp_path, chair):
    path = write_object_glb(tmp_path / "c.glb", chair.parts)
    doc = _gltf_json(path)
    names = [n["name"] for n in doc["nodes"]]
    assert names == chair.part_names
    assert len(doc["materials"]) == chair.n_parts  # one per part, named after it
    by_name = {m["name"]: m for m in doc["materials"]}
    for node in doc["nodes"]:
        mesh = doc["meshes"][node["mesh"]]
        prim = mesh["primitives"][0]
        label = mesh["extras"]["label"]
        mat = doc["materials"][prim["material"]]
        assert mat["name"] == node["name"] and mesh["extras"]["part"] == node["name"]
        np.testing.assert_allclose(mat["pbrMetallicRoughness"]["baseColorFactor"][:3],
                                   np.round(label_color(label) * 255) / 255, atol=1e-9)
    assert set(by_name) == set(chair.part_names)
    # reading it back with the glTF convention gives the parts in the project frame again
    back = read_mesh_parts(path)
    for a, b in zip(back, chair.parts):
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-6)


def test_label_colours_fixed_for_known_labels_and_stable_for_others():
    np.testing.assert_allclose(label_color("leg"), LABEL_COLORS["leg"])
    a, b = label_color("lamp_shade"), label_color("lamp_shade")
    np.testing.assert_array_equal(a, b)
    assert a.shape == (3,) and np.all((a >= 0) & (a <= 1))
    assert not np.allclose(label_color("lamp_shade"), label_color("lamp_base"))


def test_scene_holds_every_object_placed_with_a_node_per_object(tmp_path, chair):
    turn = Rotation.from_euler("z", 90, degrees=True).as_quat(scalar_first=True)
    placed = [(0, chair.source_id, deform_source_parts(chair, chair.default_parameters())),
              (4, "table 2", deform_source_parts(chair, chair.default_parameters(),
                                                 compose_similarity([3.0, 1.0, 0.0], turn, 1.2)))]
    path = write_scene(tmp_path / "scene.glb", placed)
    doc = _gltf_json(path)
    roots = [doc["nodes"][i] for i in doc["scenes"][0]["nodes"]]
    assert [r["name"] for r in roots] == [f"0_{chair.source_id}", "4_table-2"]
    for r, (inst, sid, parts) in zip(roots, placed):
        kids = [doc["nodes"][k]["name"] for k in r["children"]]
        assert kids == [f"{r['name']}_{p.name}" for p in parts]
    back = read_mesh_parts(path)  # glTF convention -> project frame: the placement survives
    want = [p for _, _, parts in placed for p in parts]
    assert len(back) == len(want)
    for a, b in zip(back, want):
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-5)
    raw = trimesh.load(path, force="scene").bounds  # glTF frame: the turned, scaled chair stands on Y = 0
    assert raw[0][1] == pytest.approx(0.0, abs=1e-6)
