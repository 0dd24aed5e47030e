"""The chained front-end and its bad inputs: empty, floor only, no plane, millimetres, one huge object."""
import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend import (DenoiseStepConfig, FrontendConfig, SegmentStepConfig, SupportStepConfig,
                                   TemplateChamferScorer, process_scan)
from scan2cad_jrd.frontend.denoise import DenoiseConfig
from scan2cad_jrd.frontend.support import SupportConfig
from scan2cad_jrd.geometry.canonical import normalize_points
from scan2cad_jrd.structures import PointCloud
from scan2cad_jrd.testing.box_rooms import chair_boxes, instance_iou, make_room, random_rigid, sample_boxes

CFG = FrontendConfig(denoise=DenoiseStepConfig(filter=DenoiseConfig(voxel_size=0.02)),
                     support=SupportStepConfig(detect=SupportConfig(up_hint="+z", max_hint_angle_deg=60)))


@pytest.fixture(scope="module")
def room_scan():
    cloud, _ = make_room(31, n_objects=5, density=2500)
    m = random_rigid(7, max_tilt_deg=25.0)
    return cloud.transformed(m), m


def test_room_chain(room_scan):
    cloud, m = room_scan
    res = process_scan(cloud, CFG)
    truth = cloud.attributes["instance"]
    iou = instance_iou([o.instance_index for o in res.objects], truth)
    assert np.mean(iou.max(1) >= 0.5) >= 0.9
    up_true = m[:3, :3] @ [0, 0, 1.0]
    assert np.degrees(np.arccos(np.clip(res.support.up @ up_true, -1, 1))) < 2.0
    for obj in res.objects:
        # canonical -> scan frame is the identity on the object's own points
        np.testing.assert_allclose(obj.points_world(), cloud.points[obj.instance_index], atol=1e-6)
        lo, hi = obj.points_canonical.min(0), obj.points_canonical.max(0)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0)
        # the canonical frame is gravity-aligned: Z of the canonical frame is world up
        up_c = obj.canonical_from_world[:3, :3] @ up_true
        assert np.degrees(np.arccos(up_c[2] / np.linalg.norm(up_c))) < 2.0
    assert res.warnings == []


def test_given_instances_skip_clustering(room_scan):
    cloud, _ = room_scan
    res = process_scan(cloud, FrontendConfig(denoise=CFG.denoise, support=CFG.support,
                                             segment=SegmentStepConfig(instance_attribute="instance")))
    assert len(res.objects) == len(np.unique(cloud.attributes["instance"][cloud.attributes["instance"] >= 0]))
    for obj in res.objects:
        assert len(np.unique(cloud.attributes["instance"][obj.instance_index])) == 1


def test_chain_with_yaw_scorer():
    rng = np.random.default_rng(8)
    chair = sample_boxes(chair_boxes(0.0, 0.0), 6000.0, rng)
    template = normalize_points(chair)[0]
    floor = np.c_[rng.uniform(-2, 2, (40000, 2)), rng.normal(0, 0.002, 40000)]
    yaw = np.radians(-90.0)  # scanned chair faces +X
    c, s = np.cos(yaw), np.sin(yaw)
    turned = chair @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    res = process_scan(PointCloud(np.concatenate([floor, turned])), CFG, yaw_scorer=TemplateChamferScorer(template))
    assert len(res.objects) == 1 and len(res.yaws) == 1
    assert np.degrees(res.objects[0].yaw) == pytest.approx(90.0, abs=1.0)
    cloud = np.concatenate([floor, turned])
    np.testing.assert_allclose(res.objects[0].points_world(), cloud[res.objects[0].instance_index], atol=1e-6)
    # the floor band keeps the feet of the legs, and at most a few floor points beside them
    assert np.mean(res.objects[0].instance_index >= 40000) > 0.99


# --- bad input ------------------------------------------------------------------------------------------


def test_empty_scan_is_an_input_error():
    with pytest.raises(InputError, match="0 points"):
        process_scan(PointCloud(np.zeros((0, 3)), source_file="empty.ply"))


def test_floor_only_gives_no_objects_and_a_warning():
    rng = np.random.default_rng(9)
    floor = np.c_[rng.random((50000, 2)) * 4.0, rng.normal(0, 0.003, 50000)]
    res = process_scan(PointCloud(floor), CFG)
    assert res.objects == []
    assert res.support.support_kind in ("floor", "table")
    assert any("no objects found" in w for w in res.warnings)


def test_no_plane_single_object_in_the_air():
    rng = np.random.default_rng(10)
    d = rng.normal(size=(20000, 3))
    blob = d / np.linalg.norm(d, axis=1, keepdims=True) * (0.3 + 0.05 * rng.random((20000, 1))) + [0, 0, 1.5]
    res = process_scan(PointCloud(blob), CFG)
    assert res.support.support_kind == "none"
    assert any("no support plane" in w for w in res.warnings)
    assert len(res.objects) == 1
    np.testing.assert_allclose(res.objects[0].points_world(), blob[res.objects[0].instance_index], atol=1e-6)


def test_millimetre_scan_is_detected_and_rescaled(room_scan):
    cloud, _ = room_scan
    mm = PointCloud(cloud.points * 1000.0, attributes=dict(cloud.attributes))
    res = process_scan(mm, CFG)
    assert any("mm" in w for w in res.warnings)
    assert res.units.scale == pytest.approx(0.001)
    assert len(res.objects) >= 4
    obj = res.objects[0]
    np.testing.assert_allclose(obj.points_world(), mm.points[obj.instance_index], atol=1e-6 * 1000)


def test_one_huge_object_is_reported():
    rng = np.random.default_rng(11)
    floor = np.c_[rng.random((60000, 2)) * [12.0, 4.0], rng.normal(0, 0.002, 60000)]
    lo, hi = np.array([1.0, 1.0, 0.0]), np.array([11.0, 3.0, 1.2])  # a 10 m long block
    block = sample_boxes([(lo, hi)], 1500.0, rng)
    res = process_scan(PointCloud(np.concatenate([floor, block])), CFG)
    assert res.objects == []
    assert any("max_size" in w for w in res.warnings)
