"""Thin floor-standing panels and unsupported pieces: recognised, joined to their object, or dropped."""
import numpy as np
import pytest

from scan2cad_jrd.frontend.remnants import RemnantConfig, is_thin_panel, is_unsupported, merge_remnants
from scan2cad_jrd.frontend.segment import SegmentConfig, keep_instance


def _box(lo, hi, n, rng):
    return rng.uniform(lo, hi, (n, 3))


def _turn(pts, deg):
    a = np.radians(deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return pts @ rot.T


def test_thin_panel_is_recognised_at_any_heading():
    """An 8 x 26 cm panel 67 cm high on the floor (a wall piece) is a thin panel at any heading; a
    5 x 5 cm leg (not elongated), a 30 cm deep box, a panel hanging 30 cm above the floor and a
    1.2 m long one (a cabinet side, a wall strip) are not."""
    rng = np.random.default_rng(0)
    panel = _box([0, 0, 0], [0.26, 0.08, 0.67], 600, rng)
    for deg in (0, 40, 90, 145):
        assert is_thin_panel(_turn(panel, deg))
    assert not is_thin_panel(_box([0, 0, 0], [0.05, 0.05, 0.7], 600, rng))
    assert not is_thin_panel(_box([0, 0, 0], [0.4, 0.3, 0.5], 600, rng))
    assert not is_thin_panel(_box([0, 0, 0.3], [0.4, 0.06, 0.7], 600, rng))
    assert not is_thin_panel(_box([0, 0, 0], [1.2, 0.06, 0.7], 600, rng))
    assert not is_thin_panel(panel, RemnantConfig(max_thickness=0.0))


def test_unsupported_piece_has_nothing_under_it():
    """A piece at 0.7 m with nothing under its footprint is unsupported, also over the feet of a
    table 50 cm below it; the same piece on a cabinet top, or a piece on the floor, is not."""
    rng = np.random.default_rng(1)
    piece = _box([0, 0, 0.70], [0.2, 0.15, 0.76], 150, rng)
    beside = _box([0.5, 0, 0], [1.0, 0.5, 0.7], 800, rng)
    under = _box([-0.1, -0.1, 0], [0.3, 0.3, 0.69], 800, rng)
    assert is_unsupported(piece, beside)
    assert is_unsupported(piece, np.vstack([beside, _box([-0.1, -0.1, 0], [0.3, 0.3, 0.2], 300, rng)]))
    assert not is_unsupported(piece, np.vstack([beside, under]))
    assert not is_unsupported(_box([0, 0, 0.0], [0.2, 0.15, 0.3], 150, rng), beside)


def _instances(*parts):
    pts = np.vstack(parts)
    ends = np.cumsum([len(p) for p in parts])
    return pts, [np.arange(e - len(p), e) for p, e in zip(parts, ends)]


def test_merge_remnants_joins_cut_off_pieces_and_keeps_objects():
    """A table (1500 points) with a cut-off side panel 15 cm away and a piece of its top hanging
    12 cm beyond its edge: both join it. A chair 20 cm beside it (a floor-standing box, 600 points) and a
    wall panel 1 m away stay; the wall panel is then dropped by the object filter."""
    rng = np.random.default_rng(2)
    table = np.vstack([_box([0, 0, 0.70], [0.8, 0.6, 0.74], 1200, rng),
                       _box([0.0, 0.0, 0.0], [0.05, 0.05, 0.7], 150, rng),
                       _box([0.75, 0.55, 0.0], [0.8, 0.6, 0.7], 150, rng)])
    side = _box([0.95, 0.1, 0.0], [0.99, 0.45, 0.6], 300, rng)  # 15 cm beyond the table's edge
    top_piece = _box([-0.32, 0.2, 0.71], [-0.12, 0.35, 0.75], 120, rng)  # 12 cm beyond it, in the air
    chair = _box([0.1, 0.8, 0.0], [0.55, 1.25, 0.9], 600, rng)  # 20 cm beside it
    wall = _box([3.0, -1.0, 0.0], [3.07, -0.7, 0.6], 400, rng)
    pts, inst = _instances(table, side, top_piece, chair, wall)
    merged, n = merge_remnants(pts, inst)
    assert n == 2
    sizes = sorted(len(i) for i in merged)
    assert sizes == [400, 600, 1500 + 300 + 120]
    cfg = SegmentConfig()
    kept = [i for i in merged if keep_instance(pts[i], cfg, [])]
    assert sorted(len(i) for i in kept) == [600, 1920]
    # what may not take remnants (a wall strip the object filter drops afterwards) takes none
    assert merge_remnants(pts, inst, can_join=[False, True, True, True, True])[1] == 0
    # off: nothing merges, and without the drop the wall panel is kept
    assert merge_remnants(pts, inst, RemnantConfig(distance=0.0)) == (inst, 0)
    assert keep_instance(pts[inst[4]], SegmentConfig(remnants=RemnantConfig(drop_panels=False)), [])


def test_merge_remnants_leaves_a_big_floating_piece_alone():
    """A chair whose legs the scan lost (a seat and back from 0.4 m, 900 points) 10 cm from a table
    (1500 points) has more than max_share of its points: it stays an object."""
    rng = np.random.default_rng(3)
    table = _box([0, 0, 0.0], [0.8, 0.6, 0.74], 1500, rng)
    seat = _box([0.9, 0.0, 0.4], [1.35, 0.45, 0.9], 900, rng)
    pts, inst = _instances(table, seat)
    assert merge_remnants(pts, inst)[1] == 0
    assert merge_remnants(pts, inst, RemnantConfig(max_share=0.7))[1] == 1


def test_remnant_config_is_checked():
    with pytest.raises(ValueError):
        RemnantConfig(max_share=0.0)
    with pytest.raises(ValueError):
        RemnantConfig(min_elongation=0.5)
