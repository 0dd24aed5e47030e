"""The up-axis rule: ground, view and height cues on known shapes, the convention fallback, the
collection vote, readers with up_axis=None/"auto", and the shared Poly Haven (Y up) and IKEA
(Z up, though .glb) sets."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from scan2cad_jrd.io.meshes import merge_parts, read_mesh_parts, write_mesh, write_scene_glb
from scan2cad_jrd.io.up_axis import (UpAxisConfig, collection_up_axis, convention_up_axis, decide_up_axis,
                                     lies_on_its_side, upright_evidence, warn_if_on_its_side)
from scan2cad_jrd.testing.shapes import box_chair_parts, box_part

Y_UP_FROM_Z_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # (x, y, z) -> (x, z, -y)


def _mesh(parts, centre=True):
    v, f = merge_parts(parts)
    if centre:
        v = v - (v.min(0) + v.max(0)) / 2  # off every zero plane: no ground cue
    return v, f


def _table():
    parts = [box_part([1.2, 0.8, 0.04], [0, 0, 0.73], "top")]
    parts += [box_part([0.05, 0.05, 0.71], [x, y, 0.355], f"leg{i}")
              for i, (x, y) in enumerate([(-0.55, -0.35), (0.55, -0.35), (-0.55, 0.35), (0.55, 0.35)])]
    return parts


def test_view_cue_reads_a_centred_table_upright_in_both_conventions():
    v, f = _mesh(_table())
    ev = upright_evidence(v, f)
    assert (ev.axis, ev.cue) == ("z", "view")
    assert ev.cover["z"] > 0.9 and ev.cover["y"] < 0.3  # from above: the top; from the side: legs
    ev_y = upright_evidence(v @ Y_UP_FROM_Z_UP.T, f)
    assert (ev_y.axis, ev_y.cue) == ("y", "view")


def test_height_cue_reads_a_closed_cabinet_box():
    v, f = _mesh([box_part([0.6, 0.4, 1.2], [0, 0, 0.6], "carcass")])
    ev = upright_evidence(v, f)
    assert ev.cover["z"] == pytest.approx(ev.cover["y"], abs=0.05)  # a box looks the same both ways
    assert (ev.axis, ev.cue) == ("z", "height")
    assert upright_evidence(v @ Y_UP_FROM_Z_UP.T, f).axis == "y"


def test_ground_cue_wins_and_a_cube_stays_undecided():
    v, f = _mesh(box_chair_parts(), centre=False)  # stands on z = 0
    assert (upright_evidence(v, f).axis, upright_evidence(v, f).cue) == ("z", "ground")
    vy = v @ Y_UP_FROM_Z_UP.T  # now on y = 0, its front towards +z
    assert (upright_evidence(vy, f).axis, upright_evidence(vy, f).cue) == ("y", "ground")
    cube = trimesh.creation.box(extents=[1, 1, 1])
    ev = upright_evidence(cube.vertices, cube.faces)
    assert (ev.axis, ev.cue) == (None, "none")
    assert decide_up_axis(ev, "y") == "y" and decide_up_axis(ev, "z") == "z"
    assert not lies_on_its_side(ev, "y")


def test_config_and_argument_checks():
    with pytest.raises(ValueError, match="height_ratio"):
        UpAxisConfig(height_ratio=1.0)
    with pytest.raises(ValueError, match="face"):
        upright_evidence(np.zeros((3, 3)), np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="up_axis"):
        decide_up_axis(upright_evidence(*_mesh(_table())), "x")
    assert convention_up_axis("a/b.GLB") == "y" and convention_up_axis("a.gltf") == "y"
    assert convention_up_axis("a.obj") == "z" and convention_up_axis("a.ply") == "z"


def test_readers_follow_the_convention_by_default_and_the_geometry_with_auto(tmp_path):
    chair = box_chair_parts()
    v_true, _ = merge_parts(chair)
    gltf = write_scene_glb(tmp_path / "gltf.glb", chair)  # written the glTF way: +Y up
    like_ikea = write_scene_glb(tmp_path / "zup.glb", chair, up_axis="z")  # a .glb written Z up
    np.testing.assert_allclose(merge_parts(read_mesh_parts(gltf))[0], v_true, atol=1e-6)  # default: Y
    np.testing.assert_allclose(merge_parts(read_mesh_parts(gltf, up_axis="auto"))[0], v_true, atol=1e-6)
    lying = merge_parts(read_mesh_parts(like_ikea))[0]  # the convention alone lays it on its back
    assert np.ptp(lying[:, 2]) == pytest.approx(np.ptp(v_true[:, 1]), abs=1e-6)
    np.testing.assert_allclose(merge_parts(read_mesh_parts(like_ikea, up_axis="auto"))[0], v_true, atol=1e-6)
    cube = trimesh.creation.box(extents=[1, 1, 1])
    write_mesh(tmp_path / "cube.ply", cube.vertices + [0, 0, 3], cube.faces)
    (c,) = read_mesh_parts(tmp_path / "cube.ply", up_axis="auto")  # undecided: PLY convention, Z up
    np.testing.assert_allclose(c.vertices, cube.vertices + [0, 0, 3], atol=1e-9)
    with pytest.raises(ValueError, match="up_axis"):
        read_mesh_parts(gltf, up_axis="x")


def test_collection_vote_majority_tie_and_dissenters():
    table = upright_evidence(*_mesh(_table()))  # z
    turned = upright_evidence(_mesh(_table())[0] @ Y_UP_FROM_Z_UP.T, _mesh(_table())[1])  # y
    cube = trimesh.creation.box(extents=[1, 1, 1])
    none = upright_evidence(cube.vertices, cube.faces)
    axis, dissent = collection_up_axis({"a": table, "b": table, "c": turned, "d": none}, "y")
    assert axis == "z" and dissent == ("c",)
    assert collection_up_axis({"a": table, "c": turned}, "y") == ("y", ("a",))  # a tie: the convention
    assert collection_up_axis({"d": none}, "z") == ("z", ())


def test_warning_names_a_model_that_would_lie_on_its_side(caplog):
    ev = upright_evidence(*_mesh(_table()))
    with caplog.at_level(logging.WARNING, logger="scan2cad_jrd.io.up_axis"):
        assert warn_if_on_its_side("table_7", ev, "y")
        assert not warn_if_on_its_side("table_7", ev, "z")
    assert caplog.text.count("table_7") == 1 and "lie on its side" in caplog.text and "--up z" in caplog.text


@pytest.mark.shared
def test_shared_polyhaven_is_read_y_up_and_ikea_z_up(shared_data):
    ph = sorted((shared_data / "cad" / "polyhaven").glob("*.glb"))
    ikea = sorted((shared_data / "cad" / "ikea").glob("*.glb"))
    if not ph or not ikea:
        pytest.skip("shared Poly Haven or IKEA models not found")
    for f in ph:
        ev = upright_evidence(*merge_parts(read_mesh_parts(f, up_axis="z")))
        assert (ev.axis, ev.cue) == ("y", "ground"), (f.name, ev.describe())
        v = merge_parts(read_mesh_parts(f, up_axis="auto"))[0]
        assert abs(v[:, 2].min()) < 0.01 and v[:, 2].max() > 0.3, f.name  # stands on z = 0
    votes = {f.name: upright_evidence(*merge_parts(read_mesh_parts(f, up_axis="z"))) for f in ikea}
    right = [n for n, e in votes.items() if e.axis == "z"]
    assert len(right) >= 36, sorted(set(votes) - set(right))  # the module docstring states 36 of 39
    axis, dissent = collection_up_axis(votes, "y")  # against the glTF convention: the data decides
    assert axis == "z" and len(dissent) <= 3
