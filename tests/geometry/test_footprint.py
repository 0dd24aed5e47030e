"""The minimum-area rectangle against a brute-force sweep of the rectangle's angle (0.01° steps):
full, L-shaped (two sides seen) and one-sided (one face seen) noisy footprints of turned boxes; the
footprint angle (least area, ties by the points on the sides) follows the box's sides for all three."""
from __future__ import annotations

import math

import numpy as np
import pytest

from scan2cad_jrd.geometry.footprint import footprint_angle, min_area_rectangle


def _sweep(xy: np.ndarray, step_deg: float = 0.01):
    """(angle radians in [0, π/2), area) of the least bounding-box area over a uniform angle sweep."""
    a = np.radians(np.arange(0.0, 90.0, step_deg))
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    u = xy[None, :, 0] * c + xy[None, :, 1] * s
    v = -xy[None, :, 0] * s + xy[None, :, 1] * c
    area = (u.max(1) - u.min(1)) * (v.max(1) - v.min(1))
    i = int(np.argmin(area))
    return float(a[i]), float(area[i])


def _turn(xy: np.ndarray, deg: float) -> np.ndarray:
    a = math.radians(deg)
    return xy @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T


def _box_outline(kind: str, rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """Points on a 0.8 x 0.4 box's outline: all four sides, two (an L), or one (a face), 5 mm noise."""
    t = rng.uniform(-1, 1, n)
    sides = {"full": 4, "L": 2, "face": 1}[kind]
    side = rng.integers(0, sides, n)
    pts = np.where(side[:, None] == 0, np.c_[0.4 * t, np.full(n, -0.2)],
                   np.where(side[:, None] == 1, np.c_[np.full(n, 0.4), 0.2 * t],
                            np.where(side[:, None] == 2, np.c_[0.4 * t, np.full(n, 0.2)], np.c_[np.full(n, -0.4), 0.2 * t])))
    return pts + rng.normal(0, 0.005, pts.shape)


def _gap_deg(a: float, b: float) -> float:
    """Distance of two rectangle angles (degrees) modulo a quarter turn."""
    d = (math.degrees(a - b) + 45.0) % 90.0 - 45.0
    return abs(d)


@pytest.mark.parametrize("kind", ["full", "L", "face"])
@pytest.mark.parametrize("turn", [0.0, 17.0, 44.0, 71.5, 133.0])
def test_min_area_rectangle_matches_a_brute_force_angle_sweep(kind, turn):
    rng = np.random.default_rng([int(turn * 10), len(kind)])
    xy = _turn(_box_outline(kind, rng), turn) + np.array([1.5, -2.0])
    rect = min_area_rectangle(xy)
    ref_angle, ref_area = _sweep(xy)
    assert 0.0 <= rect.angle < math.pi / 2
    # exact calipers: never more than the sweep, and the sweep's 0.01° grid costs little area
    assert rect.area <= ref_area * (1 + 1e-9) and rect.area >= ref_area * (1 - 1e-3)
    # the hull of an L is a right triangle: its legs' and its hypotenuse's rectangles tie in area,
    # so only the area is compared there
    if kind != "L":
        assert _gap_deg(rect.angle, ref_angle) < 0.5
        assert _gap_deg(rect.angle, math.radians(turn)) < 2.0  # the box's sides (within the noise)
    # the footprint angle follows the box's sides for every view, the L included
    assert _gap_deg(footprint_angle(xy), math.radians(turn)) < 2.0
    # it encloses the points: in its frame every point lies within its extents of its centre
    c, s = math.cos(rect.angle), math.sin(rect.angle)
    d = xy - rect.center
    local = np.c_[d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c]
    assert np.all(np.abs(local) <= rect.extents / 2 + 1e-9)
    assert rect.extents.prod() == pytest.approx(rect.area, rel=1e-9)


def test_degenerate_footprints_follow_their_line_and_bad_input_is_refused():
    t = np.linspace(-1, 1, 50)
    line = _turn(np.c_[t, np.zeros_like(t)], 30.0)
    rect = min_area_rectangle(line)
    assert _gap_deg(rect.angle, math.radians(30.0)) < 1e-6 and rect.area == pytest.approx(0.0, abs=1e-12)
    assert _gap_deg(footprint_angle(line), math.radians(30.0)) < 1e-6
    assert min_area_rectangle(np.array([[0.3, 0.4]])).area == 0.0
    with pytest.raises(ValueError):
        min_area_rectangle(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        min_area_rectangle(np.array([[0.0, np.nan], [1.0, 1.0], [0.0, 1.0]]))
