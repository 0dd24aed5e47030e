"""The front-end on rooms from the virtual scanner (``synth.scenes``): floor, instances, round trip."""
import numpy as np
import pytest

from scan2cad_jrd.frontend import FrontendConfig, SupportStepConfig, process_scan
from scan2cad_jrd.frontend.support import SupportConfig
from scan2cad_jrd.testing.box_rooms import instance_iou

scenes = pytest.importorskip("scan2cad_jrd.synth.scenes")
scanner = pytest.importorskip("scan2cad_jrd.synth.scanner")

SEEDS = [2001, 2002, 2003, 2004, 2005, 2006]


@pytest.fixture(scope="module")
def results():
    out = []
    for seed in SEEDS:
        scene = scenes.compose_scene(scenes.SceneConfig(clutter_probability=0.0), seed=seed)
        ss = scenes.scan_scene(scene, n_views=2, config=scanner.ScannerConfig(width=320, height=240), seed=seed)
        cloud = ss.scan.to_point_cloud()
        res = process_scan(cloud, FrontendConfig(support=SupportStepConfig(detect=SupportConfig(up_hint="+z"))))
        out.append((scene, cloud, res))
    return out


def test_floor_within_two_degrees(results):
    for _, _, res in results:
        assert np.degrees(np.arccos(np.clip(res.support.up[2], -1, 1))) < 2.0
        assert res.support.support_kind == "floor"


def test_instance_recall_without_touching_objects(results):
    """Furniture never touches in these rooms (no clutter): recall >= 0.9 at IoU 0.5 over all rooms,
    on the cloud that was segmented (floor and walls removed), for objects with >= 300 points there."""
    hits = total = 0
    for _, cloud, res in results:
        truth = cloud.attributes["instance"][res.segment_index]
        ids, sizes = np.unique(truth[truth >= 0], return_counts=True)
        visible = ids[sizes >= 300]
        iou = instance_iou(res.segment.instances, np.where(np.isin(truth, visible), truth, -1))
        hits += int(np.sum(iou.max(1) >= 0.5)) if iou.size else 0
        total += len(visible)
        # the objects are the segmented instances, mapped to the input cloud
        for inst, obj in zip(res.segment.instances, res.objects):
            np.testing.assert_array_equal(res.segment_index[inst], obj.instance_index)
    print(f"furniture recall {hits}/{total}")
    assert total >= 12
    assert hits / total >= 0.9


def test_objects_map_back_to_the_scan(results):
    for _, cloud, res in results:
        for obj in res.objects:
            np.testing.assert_allclose(obj.points_world(), cloud.points[obj.instance_index], atol=1e-6)
