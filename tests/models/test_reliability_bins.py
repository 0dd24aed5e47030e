"""The confidence's reliability table: known counts, shares and means per bin."""
import math

import numpy as np
import pytest

from scan2cad_jrd.models.confidence import reliability_bins


def test_reliability_bins_known_answer():
    conf = np.array([0.05, 0.1, 0.25, 0.5, 0.55, 0.9, 1.0])
    right = np.array([False, False, True, False, True, True, True])
    bins = reliability_bins(conf, right)
    assert [b[0] for b in bins] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8])
    assert [b[1] for b in bins] == [2, 1, 2, 0, 2]  # 1.0 falls in the last, closed bin
    assert bins[0][2] == 0.0 and bins[1][2] == 1.0 and bins[2][2] == 0.5 and bins[4][2] == 1.0
    assert math.isnan(bins[3][2]) and math.isnan(bins[3][3])
    assert bins[2][3] == pytest.approx(0.525, abs=1e-12) and bins[4][3] == pytest.approx(0.95, abs=1e-12)
    assert sum(b[1] for b in bins) == len(conf)


def test_reliability_bins_checks_shapes():
    with pytest.raises(ValueError, match="conf"):
        reliability_bins(np.zeros(3), np.zeros(2, bool))
