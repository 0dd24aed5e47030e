"""Screened Poisson surface of a point cloud (known answer: a sphere)."""
from __future__ import annotations

import numpy as np

from scan2cad_jrd.geometry.poisson import PoissonConfig, poisson_samples


def test_poisson_of_a_sphere_is_a_sphere():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(3000, 3))
    p = 0.4 * p / np.linalg.norm(p, axis=1, keepdims=True)
    s = poisson_samples(p, PoissonConfig(depth=6, density_quantile=0.0, n_samples=1000))
    r = np.linalg.norm(s, axis=1)
    assert s.shape == (1000, 3) and abs(np.median(r) - 0.4) < 0.01 and r.max() < 0.44
