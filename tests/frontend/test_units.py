"""Unit detection and conversion."""
import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.units import UnitsConfig, detect_unit, resolve_units, to_metres
from scan2cad_jrd.structures import PointCloud


def _room(scale):
    pts = np.random.default_rng(0).random((1000, 3)) * [5.0, 4.0, 2.5]
    return PointCloud(pts * scale)


@pytest.mark.parametrize("diag,unit", [(6.0, "m"), (0.3, "m"), (6000.0, "mm"), (300.0, "cm"), (1500.0, "mm"),
                                       (1e9, None), (1e-5, None)])
def test_detect_unit(diag, unit):
    assert detect_unit(diag) == unit


def test_millimetre_scan_is_rescaled_with_a_warning():
    cloud = _room(1000.0)
    res = resolve_units(cloud)
    assert res.detected_unit == "mm" and res.scale == 0.001 and res.suggested_scale == 0.001
    assert any("mm" in w and "0.001" in w for w in res.warnings)
    out = to_metres(cloud, res)
    np.testing.assert_allclose(out.points, _room(1.0).points, atol=1e-9)
    assert out.units == "m"


def test_warn_only_mode_keeps_the_points():
    cloud = _room(1000.0)
    res = resolve_units(cloud, UnitsConfig(apply_suggested=False))
    assert res.scale == 1.0 and res.suggested_scale == 0.001 and res.warnings
    assert to_metres(cloud, res) is cloud


def test_declared_units_are_honoured():
    res = resolve_units(_room(1.0), UnitsConfig(units="cm"))
    assert res.scale == 0.01 and not res.warnings
    cloud = _room(100.0)
    cloud.units = "cm"
    res = resolve_units(cloud)
    assert res.scale == 0.01
    np.testing.assert_allclose(to_metres(cloud, res).points, _room(1.0).points, atol=1e-9)
    assert resolve_units(_room(1.0)).scale == 1.0


def test_bad_units_config():
    with pytest.raises(InputError, match="units"):
        UnitsConfig(units="inch")
    cloud = _room(1.0)
    cloud.units = "furlong"
    with pytest.raises(InputError, match="furlong"):
        resolve_units(cloud)


@pytest.mark.parametrize("scale, config, file_units, want", [
    (1.0, UnitsConfig(), "m", ("m", "detected", "m", 1.0)),
    (1000.0, UnitsConfig(), "m", ("mm", "detected", "mm", 0.001)),
    (1000.0, UnitsConfig(apply_suggested=False), "m", ("m", "assumed", "mm", 1.0)),
    (1000.0, UnitsConfig(units="mm"), "m", ("mm", "config", "mm", 0.001)),
    (100.0, UnitsConfig(), "cm", ("cm", "file", "cm", 0.01)),
    (1e9, UnitsConfig(), "m", ("m", "assumed", None, 1.0)),
])
def test_the_decision_is_recorded(scale, config, file_units, want):
    cloud = _room(scale)
    cloud.units = file_units
    res = resolve_units(cloud, config)
    assert (res.input_unit, res.decided_by, res.detected_unit, res.scale) == want
    doc = res.to_json()
    assert doc["input_unit"] == want[0] and doc["scale_to_metres"] == want[3] and doc["detected_unit"] == want[2]
