"""Denoising: chunked voxel grid against a slow reference, outliers, target counts, big inputs."""
import tracemalloc

import numpy as np
import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.frontend.denoise import (
    DenoiseConfig,
    count_voxels,
    denoise,
    voxel_representatives,
    voxel_size_for_target,
)
from scan2cad_jrd.structures import PointCloud


def _slow_representatives(points, size):
    """Reference: a dict of voxels, then the point nearest each voxel's centroid."""
    lo = points.min(0)
    cells = {}
    for i, p in enumerate(points):
        cells.setdefault(tuple(np.floor((p - lo) / size).astype(int)), []).append(i)
    out = []
    for idx in cells.values():
        c = points[idx].mean(0)
        out.append(idx[int(np.argmin(((points[idx] - c) ** 2).sum(1)))])
    return np.sort(np.array(out))


def test_voxel_representatives_match_reference_and_chunking():
    pts = np.random.default_rng(0).random((3000, 3)) * [1.0, 0.7, 0.4]
    ref = _slow_representatives(pts, 0.1)
    np.testing.assert_array_equal(voxel_representatives(pts, 0.1, chunk_points=1_000_000), ref)
    np.testing.assert_array_equal(voxel_representatives(pts, 0.1, chunk_points=1000), ref)
    assert count_voxels(pts, 0.1, 1000) == len(ref)


def _plane_with_outliers(seed, n=40000, n_out=400):
    rng = np.random.default_rng(seed)
    plane = np.c_[rng.random((n, 2)) * 2.0, rng.normal(0, 0.002, n)]
    out = rng.uniform([0, 0, 0.1], [2, 2, 1.0], (n_out, 3))
    pts = np.concatenate([plane, out])
    flag = np.r_[np.zeros(n, np.int64), np.ones(n_out, np.int64)]
    return PointCloud(pts, attributes={"outlier": flag})


def test_outliers_are_removed_and_indices_point_into_the_input():
    cloud = _plane_with_outliers(1)
    res = denoise(cloud, DenoiseConfig(voxel_size=None, statistical_nb_neighbors=20, statistical_std_ratio=2.0,
                                       radius_nb_points=5, radius=0.05))
    kept_out = cloud.attributes["outlier"][res.kept_index]
    assert kept_out.sum() <= 0.05 * 400  # >= 95 % of the outliers removed
    assert len(res.kept_index) - kept_out.sum() >= 0.97 * 40000  # few surface points lost
    np.testing.assert_array_equal(res.cloud.points, cloud.points[res.kept_index])
    np.testing.assert_array_equal(res.cloud.attributes["outlier"], kept_out)
    assert np.all(np.diff(res.kept_index) > 0)
    assert res.counts["input"] == 40400 and res.counts["voxel"] == 40400
    assert res.counts["input"] >= res.counts["statistical"] >= res.counts["radius"] == len(res.kept_index)


def test_voxel_downsampling_spacing():
    cloud = _plane_with_outliers(2, n_out=0)
    res = denoise(cloud, DenoiseConfig(voxel_size=0.05, statistical_nb_neighbors=0))
    # A 2 x 2 m plane in 5 cm voxels: 40 x 40 cells (the noise keeps it in one layer).
    assert res.counts["voxel"] == pytest.approx(1600, abs=45)
    assert res.voxel_size == 0.05


def test_target_point_count():
    cloud = _plane_with_outliers(3, n_out=0)
    res = denoise(cloud, DenoiseConfig(voxel_size=None, target_points=5000, statistical_nb_neighbors=0))
    assert abs(len(res.kept_index) / 5000 - 1) <= 0.1
    assert voxel_size_for_target(cloud.points, 5000) == pytest.approx(res.voxel_size)
    small = denoise(cloud, DenoiseConfig(target_points=10**6, statistical_nb_neighbors=0))
    assert len(small.kept_index) == len(cloud) and small.voxel_size is None


def _flat_floor(n, seed):
    rng = np.random.default_rng(seed)
    pts = np.empty((n, 3))
    pts[:, :2] = rng.random((n, 2)) * [10.0, 8.0]
    pts[:, 2] = rng.normal(0, 0.003, n)
    return PointCloud(pts)


def _peak_bytes(cloud, chunk):
    tracemalloc.start()
    res = denoise(cloud, DenoiseConfig(voxel_size=0.05, statistical_nb_neighbors=0, chunk_points=chunk))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return res, peak


def test_large_cloud_in_bounded_memory():
    """A 3M-point cloud: the chunked grid's temporary memory depends on the chunk, not on the cloud."""
    n = 3_000_000
    small, peak_small = _peak_bytes(_flat_floor(n // 2, 4), 250_000)
    big, peak_big = _peak_bytes(_flat_floor(n, 5), 250_000)
    assert big.counts["voxel"] == pytest.approx(200 * 160, rel=0.02)
    assert small.counts["voxel"] == pytest.approx(200 * 160, rel=0.02)
    input_bytes = n * 3 * 8
    # Doubling the cloud leaves the peak about where it was; it stays well below the input's size.
    assert peak_big < 1.25 * peak_small, f"peak {peak_big / 1e6:.0f} MB vs {peak_small / 1e6:.0f} MB at half the size"
    assert peak_big < 0.75 * input_bytes, f"peak {peak_big / 1e6:.0f} MB for a {input_bytes / 1e6:.0f} MB input"


def test_empty_and_bad_config():
    res = denoise(PointCloud(np.zeros((0, 3))))
    assert len(res.kept_index) == 0 and res.warnings
    with pytest.raises(InputError, match="voxel_size"):
        DenoiseConfig(voxel_size=0.0)
    with pytest.raises(InputError, match="PointCloud"):
        denoise(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        voxel_representatives(np.zeros((3, 2)), 0.1)


@pytest.mark.parametrize("make", [
    lambda rng: rng.random((5000, 3)) * 1e30,  # the whole scan at an absurd scale
    lambda rng: np.r_[rng.random((4999, 3)), [[1e30, -1e30, 1e30]]],  # one wild point
    lambda rng: np.r_[rng.random((4999, 3)), [[1.7e308, 0.0, -1.7e308]]],  # the span overflows float64
])
def test_absurd_coordinates_are_a_units_error_not_an_overflow(make):
    cloud = PointCloud(make(np.random.default_rng(0)))
    with np.errstate(all="raise"):  # no silent int64 wrap-around or overflow on the way
        with pytest.raises(InputError, match="check the units"):
            denoise(cloud, DenoiseConfig(voxel_size=0.01))
        with pytest.raises(InputError, match="check the units"):
            count_voxels(cloud.points, 0.01)


def test_largest_grid_that_fits_still_works():
    pts = np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]])  # 1e8 cells per axis at 0.01 m: too many
    with pytest.raises(InputError, match="too small"):
        voxel_representatives(pts, 0.01)
    np.testing.assert_array_equal(voxel_representatives(pts, 1e3), [0, 1])  # 1001**3 cells fit
