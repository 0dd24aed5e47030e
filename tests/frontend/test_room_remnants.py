"""The support step keeps furniture whose faces were taken as walls; the segment step drops floor
left at floor height in rooms (not on table tops)."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from scan2cad_jrd.demo import synthetic_room_scan
from scan2cad_jrd.frontend.process import (IDENTITY_FRAME, FrontendConfig, SegmentStepConfig, SupportStepConfig,
                                           denoise_step, segment_step, support_step)
from scan2cad_jrd.structures import PointCloud


@pytest.fixture(scope="module")
def room_seed_1():
    scan = synthetic_room_scan(1)
    cfg = FrontendConfig()
    den = denoise_step(scan.cloud, cfg.denoise)
    return scan, scan.cloud.select(den.result.kept_index), den.frame


def _on_truth(points, truth, tol=0.02):
    return int(np.sum(cKDTree(truth.points).query(points)[0] <= tol))


def test_walls_that_take_every_object_are_not_removed(room_seed_1):
    """Generated depth room seed 1 shows no wall: the support finds two cabinet faces as walls, and
    removing them leaves 171 points (no object). The fallback removes the floor only: both seen
    cabinets keep their points, and a warning says why."""
    scan, cloud, frame = room_seed_1
    off = support_step(cloud, frame, SupportStepConfig(min_kept_share=0.0))
    assert len(off.support.wall_planes) == 2
    assert len(off.removal.kept_index) < 500
    on = support_step(cloud, frame, SupportStepConfig())
    assert on.support.wall_planes == [] and on.support.floor_plane is not None
    assert any("taken as object faces" in w for w in on.support.warnings)
    kept = cloud.points[on.removal.kept_index]
    for truth in scan.truth:
        if truth.n_scan_points >= 1000:  # the two cabinets the views see
            assert _on_truth(kept, truth) >= 0.5 * _on_truth(cloud.points, truth)
    with pytest.raises(ValueError):
        SupportStepConfig(min_kept_share=1.0)


def test_floor_pieces_are_dropped_in_rooms_only():
    """A 40 x 30 cm piece 12 cm high (floor left where the floor meets a wall) beside a chair-sized
    box: in a room (support "floor") the piece is dropped, the box kept; on a table top, or with the
    support unknown, both are kept."""
    rng = np.random.default_rng(0)
    piece = rng.uniform([0, 0, 0], [0.4, 0.3, 0.12], (400, 3))
    chair = rng.uniform([1.0, 0, 0], [1.45, 0.45, 0.9], (1500, 3))
    cloud = PointCloud(np.vstack([piece, chair]))
    sizes = lambda step: sorted(len(i) for i in step.instances)  # noqa: E731
    assert sizes(segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(), support_kind="floor")) == [1500]
    assert sizes(segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(), support_kind="table")) == [400, 1500]
    assert sizes(segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig())) == [400, 1500]
    assert sizes(segment_step(cloud, IDENTITY_FRAME, SegmentStepConfig(floor_min_top=0.0),
                              support_kind="floor")) == [400, 1500]
    with pytest.raises(ValueError):
        SegmentStepConfig(floor_min_top=-0.1)
