"""The real scans: the PCL depth scans (camera frame, NaN holes) go through denoise, support and
segmentation; the ScanNet room's floor removal keeps its labelled objects."""
from dataclasses import replace

import numpy as np
import pytest

from scan2cad_jrd.frontend import DenoiseConfig, SegmentConfig, SupportConfig, denoise, find_support, remove_support, \
    segment_instances

pytestmark = pytest.mark.shared

SCANS = ["milk_cartoon_all_small_clorox", "milk_color", "office1", "table_scene_mug_stereo_textured"]


@pytest.mark.parametrize("name", SCANS)
def test_pcl_scan_runs_through_the_front_end(shared_data, name):
    from scan2cad_jrd.io.points import read_points

    path = shared_data / "scans" / "pcl" / f"{name}.pcd"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    cloud = read_points(path)
    den = denoise(cloud, DenoiseConfig(voxel_size=0.01))
    assert 0 < len(den.cloud) < len(cloud)
    sup = find_support(den.cloud, SupportConfig(distance_threshold=0.02))
    g = sup.gravity_from_input
    np.testing.assert_allclose(g[:3, :3] @ g[:3, :3].T, np.eye(3), atol=1e-9)
    off = remove_support(den.cloud, sup)
    seg = segment_instances(off.cloud.transformed(g), SegmentConfig(eps=0.03))
    assert len(seg) >= 1
    if name == "milk_color":  # one pre-segmented object: no support plane, the object is one instance
        assert sup.support_kind == "none" and sup.warnings
        assert len(seg) == 1
    else:
        # camera frame: up is near -y (the sensor looks forward, at most 75 deg down) and the sensor
        # is above the support
        assert sup.support_kind in ("floor", "table")
        assert sup.up @ [0.0, -1.0, 0.0] > np.cos(np.radians(75))
        assert -sup.floor_plane[3] > 0.3
    if name == "table_scene_mug_stereo_textured":  # the mug on the table
        assert sup.support_kind == "table"
        mug = max(seg.instances, key=len)
        ext = np.ptp(off.cloud.points[mug], axis=0)
        assert 0.05 < ext.max() < 0.2


def test_scannet_room_floor_keeps_the_objects(shared_data):
    """The reconstructed ScanNet room (thick, warped floor; labelled vertices): the floor plane is
    within 0.5 deg of a plane fitted to the floor-labelled vertices, and at most 2 % of the points of
    the labelled objects go with the floor (the flat RANSAC floor and its band took 7 %)."""
    from scan2cad_jrd.geometry.planes import fit_plane
    from scan2cad_jrd.frontend.support import support_mask
    from scan2cad_jrd.io.scannet import SCANNET_CEILING, SCANNET_FLOOR, SCANNET_WALL, read_scannet_scene

    folder = shared_data / "scans" / "scannet_scene0000_00"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    scene = read_scannet_scene(folder)
    den = denoise(scene.cloud, DenoiseConfig(voxel_size=0.01))
    pts, label, inst = den.cloud.points, den.cloud.attributes["label"], den.cloud.attributes["instance"]
    n_ref, _ = fit_plane(pts[label == SCANNET_FLOOR])
    objects = (inst >= 0) & ~np.isin(label, [SCANNET_WALL, SCANNET_FLOOR, SCANNET_CEILING])
    lost = {}
    for name, cfg in (("before", SupportConfig(robust_floor=False, keep_columns=False)), ("after", SupportConfig(keep_columns=True))):
        sup = find_support(den.cloud, cfg)
        walls = support_mask(pts, replace(sup, floor_plane=None))
        floor = support_mask(pts, sup) & ~walls
        lost[name] = floor[objects].mean()
        tilt = np.degrees(np.arccos(min(1.0, abs(float(sup.up @ n_ref)))))
        if name == "after":
            assert tilt < 0.5
            assert sup.support_kind == "floor" and sup.method == "planes"
            assert floor[label == SCANNET_FLOOR].mean() > 0.8  # most of the labelled floor still goes
    assert lost["after"] <= 0.02 < 0.05 < lost["before"]


def test_scannet_room_walls_keep_the_furniture(shared_data):
    """The reconstructed ScanNet room (walls warped by several cm): with the wall rule
    ``SupportConfig.wall_columns`` (the default) the 22 furniture objects lose 0.5 % of their points
    to the walls on average and one of them more than 2 % (the flat band: 5.1 %, 11 of them); the rule
    leaves more of the wall-labelled points (54 % removed against 64 %: curtain and warp pieces in
    front of the wall's surface)."""
    from scan2cad_jrd.frontend.support import support_mask
    from scan2cad_jrd.io.scannet import SCANNET_WALL, read_scannet_scene

    folder = shared_data / "scans" / "scannet_scene0000_00"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    scene = read_scannet_scene(folder)
    den = denoise(scene.cloud, DenoiseConfig(voxel_size=0.01))
    pts, label, inst = den.cloud.points, den.cloud.attributes["label"], den.cloud.attributes["instance"]
    furniture = {"desk", "cabinet", "nightstand", "table", "bed", "bookshelf", "couch", "stool", "trashcan", "tv"}
    ids = sorted(g for g, n in scene.instance_labels.items() if n in furniture)
    assert len(ids) == 22
    out = {}
    for name, cfg in (("flat", SupportConfig(wall_columns=False)), ("columns", SupportConfig())):
        sup = find_support(den.cloud, cfg)
        walls = support_mask(pts, replace(sup, floor_plane=None))
        lost = np.array([walls[inst == g].mean() for g in ids])
        out[name] = (lost.mean(), int(np.sum(lost > 0.02)), support_mask(pts, sup)[label == SCANNET_WALL].mean())
    assert out["columns"][0] < 0.01 and out["columns"][1] <= 2
    assert out["flat"][0] > 0.04 and out["flat"][1] >= 8
    assert out["columns"][2] > 0.5
