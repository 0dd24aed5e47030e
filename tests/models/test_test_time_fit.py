"""The test-time fit, the free-space maps and the fit confidence, on hand-built box sources (no
database, no trained model).

Known answers: a scan of a known deformed source moved by a known pose (yaw 10°, shift 5 % of the
diagonal, scale 1.1) is fitted back to that pose and the one-sided distance drops; a batch of
pairs fits each pair as it fits alone; a shape behind the observed surface has no free-space
violation and one in front has the depth it sticks out minus the margin; the confidence is high
for the true shape and low for a bulky one that fills the seen free space at an implausible size;
the logistic calibration recovers known weights."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from scan2cad_jrd.database.contacts import contact_constraints, nullspace_projection
from scan2cad_jrd.geometry.chamfer import one_sided_chamfer
from scan2cad_jrd.geometry.deform import deform_samples, params_from_raw
from scan2cad_jrd.geometry.free_space import DepthMapConfig, build_depth_maps, free_space_violation
from scan2cad_jrd.models.confidence import (FEATURES, ConfidenceConfig, category_sizes, confidence, fit_logistic,
                                            scan_size_warning, size_d2, verdict)
from scan2cad_jrd.frontend.objects import canonicalize
from scan2cad_jrd.models.test_time_fit import (FitProblem, TestTimeFitConfig, evaluate_shapes, best_in_groups, close_to_best, fit_pairs, prescreen,
                                               problem_rows, rotation_z_torch, scene_viewpoint, stretch, yaw_starts)
from scan2cad_jrd.structures.source_batch import collate_sources
from scan2cad_jrd.training.sampling import box_source_geometry


@pytest.fixture(autouse=True)
def _one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def chair(seed: int, n_samples: int = 1024, sample_seed: int = 0):
    """A 3-part chair-like source about a unit diagonal (seat, back on the seat's rear edge, a leg
    block under it), symmetric about x = 0, with its contact-preserving projection."""
    rng = np.random.default_rng(seed)
    sw, sd, st = rng.uniform(0.2, 0.25), rng.uniform(0.2, 0.25), rng.uniform(0.03, 0.05)
    bt, bh = rng.uniform(0.03, 0.05), rng.uniform(0.18, 0.25)
    lw, lh = rng.uniform(0.06, 0.1), rng.uniform(0.15, 0.2)
    c = np.array([[0.0, 0.0, 0.0], [0.0, sd - bt, st + bh], [0.0, 0.0, -st - lh]])
    h = np.array([[sw, sd, st], [sw, bt, bh], [lw, lw, lh]])
    pairs = np.array([[0, 1], [0, 2]])
    joints = np.array([[0.0, sd - bt, st], [0.0, 0.0, -st]])
    proj = nullspace_projection(contact_constraints(pairs, joints, c, h), 18).astype(np.float32)
    return box_source_geometry(c, h, n_samples, np.random.default_rng(sample_seed), projection=proj,
                               symmetry_plane=np.array([1.0, 0.0, 0.0, 0.0], np.float32))


def moved(points: torch.Tensor, yaw_deg: float, shift, scale) -> torch.Tensor:
    """(B, S, 3) ``R_z(yaw) (scale ⊙ p) + shift``."""
    rot = rotation_z_torch(torch.full((points.shape[0],), math.radians(yaw_deg)))
    s = torch.as_tensor(scale, dtype=points.dtype)
    return torch.einsum("bij,bsj->bsi", rot, points * s) + torch.as_tensor(shift, dtype=points.dtype)


def _plain(**kw) -> TestTimeFitConfig:
    """A config without the scan-independent terms (no maps or support in these problems)."""
    base = dict(free_space_weight=0.0, support_weight=0.0, n_fit_points=1024, n_shape_samples=1024)
    base.update(kw)
    return TestTimeFitConfig(**base)


def test_recovers_a_known_pose_and_lowers_the_one_sided_distance():
    geom, scan_geom = chair(1), chair(1, n_samples=2048, sample_seed=5)  # same boxes, other samples
    batch, scan_batch = collate_sources([geom]), collate_sources([scan_geom])
    raw = 0.03 * torch.from_numpy(np.random.default_rng(2).standard_normal((1, 3, 6)).astype(np.float32))
    truth = params_from_raw(batch, raw, 1.0)
    shift = [0.05, -0.03, 0.02]
    target = moved(deform_samples(scan_batch, truth), 10.0, shift, 1.1)
    cfg = _plain(steps=300, patience=40, max_shift=0.1, prior_weight=1.0, lr_pose=0.02)
    problem = FitProblem(batch, target, torch.zeros(1, dtype=torch.int64), raw, None, torch.full((1,), float("nan")))
    out = fit_pairs(problem, cfg)
    assert math.degrees(float(out.yaw[0])) == pytest.approx(10.0, abs=1.0)
    np.testing.assert_allclose(out.shift[0].numpy(), shift, atol=0.01)
    np.testing.assert_allclose(out.scale[0].numpy(), [1.1, 1.1, 1.1], atol=0.02)
    before = float(one_sided_chamfer(target, deform_samples(batch, truth)))
    fitted = moved(deform_samples(batch, out.params), math.degrees(float(out.yaw[0])), out.shift[0], 1.0)
    after = float(one_sided_chamfer(target, fitted))
    floor = float(one_sided_chamfer(target, moved(deform_samples(batch, truth), 10.0, shift, 1.1)))  # true pose
    assert after < 0.4 * before and after < 1.1 * floor
    assert float(out.terms["chamfer"][0]) == pytest.approx(after, rel=1e-3)


def test_a_batch_of_pairs_fits_each_pair_as_it_fits_alone():
    geoms = [chair(s) for s in (3, 4, 5)]
    batch = collate_sources(geoms)
    rng = np.random.default_rng(7)
    raw = 0.02 * torch.from_numpy(rng.standard_normal((3, 3, 6)).astype(np.float32))
    targets = moved(deform_samples(batch, params_from_raw(batch, raw, 1.0)), 6.0, [0.02, 0.0, -0.01], 1.05)
    targets = targets[:, :400]  # partial: a different subset of each shape
    owner = torch.tensor([0, 0, 1])  # two candidates of object 0, one of object 1
    support = torch.tensor([float(targets[0, :, 2].min()), float("nan")])
    cfg = TestTimeFitConfig(free_space_weight=0.0, steps=25, n_shape_samples=1024)
    both = fit_pairs(FitProblem(batch, targets, owner, torch.zeros_like(raw), None, support), cfg)
    for i in range(3):
        one = collate_sources([geoms[i]])
        alone = fit_pairs(FitProblem(one, targets[i:i + 1], owner[i:i + 1], torch.zeros((1, 3, 6)), None, support), cfg)
        np.testing.assert_allclose(both.params[i].numpy(), alone.params[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(both.yaw[i].item(), alone.yaw[0].item(), atol=1e-6)
        np.testing.assert_allclose(both.score[i].item(), alone.score[0].item(), rtol=1e-5)
        assert int(both.steps[i]) == int(alone.steps[0])


def _wall(n: int = 4000, seed: int = 0) -> np.ndarray:
    """(n, 3) points of a 1 x 1 patch in the plane y = 0."""
    xz = np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 2))
    return np.stack([xz[:, 0], np.zeros(n), xz[:, 1]], 1)


def test_free_space_is_zero_behind_the_scan_and_the_overhang_in_front():
    cfg = DepthMapConfig(margin=0.03)
    maps = build_depth_maps([_wall()], [np.array([[0.0, -3.0, 0.0]])], config=cfg)
    xz = np.random.default_rng(1).uniform(-0.3, 0.3, (500, 2))
    owner = torch.zeros(1, dtype=torch.int64)

    def at(y):
        pts = np.stack([xz[:, 0], np.full(len(xz), y), xz[:, 1]], 1)
        return torch.tensor(pts[None], dtype=torch.float32, requires_grad=True)

    behind = free_space_violation(at(0.2), maps, owner).detach()
    assert float(behind.abs().max()) == 0.0
    on = free_space_violation(at(-0.02), maps, owner).detach()  # within the margin: sensor noise
    assert float(on.max()) == 0.0
    front = at(-0.2)
    v = free_space_violation(front, maps, owner)
    np.testing.assert_allclose(v.detach().numpy(), 0.2 - cfg.margin, atol=1e-5)
    v.sum().backward()  # the gradient pushes the samples back (+y, away from the sensor)
    np.testing.assert_allclose(front.grad[0, :, 1].numpy(), -1.0, atol=1e-5)
    # outside the seen patch, nothing is known
    far = torch.tensor([[[2.0, -0.2, 0.0]]])
    assert float(free_space_violation(far, maps, owner).max()) == 0.0
    # the view that saw each point: a second view that saw nothing tests nothing
    maps2 = build_depth_maps([_wall()], [np.array([[0.0, -3.0, 0.0], [0.0, 3.0, 0.0]])],
                             [np.zeros(4000, np.int64)], config=cfg)
    assert maps2.valid.tolist() == [[True, False]]
    np.testing.assert_allclose(free_space_violation(at(-0.2), maps2, owner).detach().numpy(), 0.2 - cfg.margin,
                               atol=1e-5)


def test_confidence_is_high_for_the_true_shape_and_low_for_a_bulky_implausible_one():
    geom = chair(8)
    box = box_source_geometry(np.zeros((1, 3)), np.array([[0.3, 0.35, 0.45]]), 1024, np.random.default_rng(0))
    batch = collate_sources([geom, box])
    params = batch.default_params.clone()
    truth = deform_samples(collate_sources([chair(8, 2048, 3)]), collate_sources([chair(8, 2048, 3)]).default_params)
    cam = np.array([0.0, -3.0, 1.0])
    seen = truth[0].numpy()[truth[0].numpy()[:, 1] < 0.1]  # the front half, as a sensor in front sees it
    maps = build_depth_maps([seen], [cam[None]])
    target = torch.from_numpy(np.ascontiguousarray(seen[:800], np.float32))[None].expand(2, -1, -1)
    figs = evaluate_shapes(batch, params, target, torch.zeros(2, dtype=torch.int64), maps,
                           torch.full((1,), float("nan")), TestTimeFitConfig())
    assert figs["violating_share"][0] == 0.0 and figs["violating_share"][1] > 0.02
    sizes = category_sizes(["chair"] * 3, np.array([[0.5, 0.5, 0.9], [0.55, 0.5, 0.85], [0.45, 0.55, 0.95]]))
    chair_ext = np.array([0.5, 0.5, 0.9])
    d2 = [float(size_d2(sizes, chair_ext)[0]), float(size_d2(sizes, 3 * chair_ext)[0])]
    feats = [{"coverage@0.02": figs["coverage@0.02"][i], "coverage@0.05": figs["coverage@0.05"][i],
              "violating_share": figs["violating_share"][i], "size_d2": d2[i],
              "log_chamfer": math.log10(max(figs["chamfer"][i], 1e-12))} for i in range(2)]
    cfg = ConfidenceConfig()
    good, bad = confidence(feats[0], cfg), confidence(feats[1], cfg)
    assert good > 0.6 and bad < 0.1
    assert verdict(good, cfg) == "ok" and verdict(bad, cfg) == "no good match"
    # every object implausibly sized for every category: the scan gets a warning, else none
    assert scan_size_warning([d2[1], d2[1]], cfg) is not None
    assert scan_size_warning([d2[0], d2[1]], cfg) is None and scan_size_warning([], cfg) is None


def test_logistic_calibration_recovers_known_weights():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((20000, 3))
    w = np.array([0.5, 2.0, -1.0, 0.0])
    p = 1.0 / (1.0 + np.exp(-(w[0] + x @ w[1:])))
    y = rng.random(len(x)) < p
    np.testing.assert_allclose(fit_logistic(x, y, l2=0.0), w, atol=0.1)
    assert len(ConfidenceConfig().weights) == len(FEATURES) + 1


def test_scene_viewpoint_hint():
    room = np.array([[-2.0, -2.0, 0.0], [2.0, 2.0, 1.0]])
    obj = np.array([[1.5, 1.5, 0.0], [1.9, 1.9, 0.8]])
    np.testing.assert_allclose(scene_viewpoint(room, obj, 1.5), [[0.0, 0.0, 1.5]])
    # a single-object scan (the scan hardly larger than the object, or its centre inside the
    # object's footprint): no hint
    assert scene_viewpoint(obj, obj) is None
    assert scene_viewpoint(np.array([[1.4, 1.4, 0.0], [2.2, 2.2, 1.0]]), obj) is None
    assert scene_viewpoint(np.array([[-2.0, -2.0, 0.0], [4.0, 4.0, 1.0]]), np.array([[0.5, 0.5, 0], [1.5, 1.5, 1]])) is None


def test_config_rejects_bad_values():
    for bad in ({"k": 0}, {"robust_scale": 0.0}, {"viewpoint_hint": "behind"}, {"free_space_weight": -1.0},
                {"given_start_margin": -0.1}, {"given_start_margin": float("nan")}):
        with pytest.raises(ValueError):
            TestTimeFitConfig(**bad)
    with pytest.raises(ValueError):
        ConfidenceConfig(weights=(1.0, 2.0))


def cabinet_with_back(n_samples: int = 1024, sample_seed: int = 0):
    """A box-like 2-part source: a body (0.6 x 0.3 x 0.4) and a taller back board on its +Y side
    (no half-turn symmetry), scaled to a unit bounding-box diagonal about its bbox centre."""
    c = np.array([[0.0, 0.0, 0.0], [0.0, 0.17, 0.0]])
    h = np.array([[0.3, 0.15, 0.2], [0.3, 0.02, 0.3]])
    lo, hi = (c - h).min(0), (c + h).max(0)
    c, h = (c - (lo + hi) / 2) / np.linalg.norm(hi - lo), h / np.linalg.norm(hi - lo)
    return box_source_geometry(c, h, n_samples, np.random.default_rng(sample_seed))


def _multi_start_yaw(scan: np.ndarray, cfg: TestTimeFitConfig) -> float:
    """Degrees: the turn of the shape that the fit finds for ``scan`` (K, 3) canonical, with the
    starts of ``cfg``: every start's frame (the scan turned by the start about its box centre and
    re-canonicalised, as the Fitter does), the pre-screen, the full fit of the kept starts, the best."""
    geom = cabinet_with_back()
    starts = yaw_starts(scan, cfg)
    frames = [canonicalize(scan, None, float(a)) for a in starts]
    targets = torch.tensor(np.stack([f.points_canonical for f in frames]), dtype=torch.float32)
    h = len(starts)
    batch = collate_sources([geom] * h)
    problem = FitProblem(batch, targets, torch.arange(h), torch.zeros((h, 2, 6)), None, torch.full((h,), float("nan")))
    rows, _ = prescreen(problem, torch.arange(h), torch.zeros(h, dtype=torch.int64), cfg)
    out = fit_pairs(problem_rows(problem, rows), cfg)
    best = int(torch.argmin(out.score))
    row = int(rows[best])
    # the scan turned by the start then matches the shape turned by the fitted yaw (sizes: the frame's scale)
    return float((math.degrees(float(out.yaw[best]) - float(starts[row])) + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize("turn_deg", [90.0, 180.0, -90.0, 97.0, 174.0])
def test_multi_start_fits_a_turned_box_back_to_its_yaw_and_one_start_does_not(turn_deg):
    """Known answer: a box-like scan turned by ``turn_deg`` from its source's pose is fitted back to
    that turn within 2° from the quarter-turn and footprint starts (the fit alone moves ±20°)."""
    scan_geom = cabinet_with_back(n_samples=2048, sample_seed=5)
    pts = scan_geom.samples.astype(np.float64)
    a = math.radians(turn_deg)
    rot = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    scan = canonicalize(pts @ rot.T).points_canonical
    cfg = _plain(steps=80, patience=20)
    multi = _multi_start_yaw(scan, cfg)
    assert abs((multi - turn_deg + 180.0) % 360.0 - 180.0) < 2.0
    single = _multi_start_yaw(scan, dataclasses.replace(cfg, quarter_turns=False, footprint_starts=False))
    assert abs((single - turn_deg + 180.0) % 360.0 - 180.0) > 45.0


def test_yaw_starts_are_the_quarter_turns_and_the_footprint_turns_deduplicated():
    rng = np.random.default_rng(3)
    xy = rng.uniform([-0.4, -0.15], [0.4, 0.15], (500, 2))
    a = math.radians(30.0)
    xy = xy @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T
    pts = np.c_[xy, rng.uniform(0, 0.3, 500)]
    starts = np.degrees(yaw_starts(pts, TestTimeFitConfig()))
    np.testing.assert_allclose(starts[:4], [0, 90, 180, 270], atol=1e-9)
    assert len(starts) == 8
    np.testing.assert_allclose(np.sort(starts[4:]), [60, 150, 240, 330], atol=1.0)  # turning by -30° (+ k 90°) aligns it
    aligned = np.c_[rng.uniform([-0.4, -0.15], [0.4, 0.15], (500, 2)), np.zeros(500)]
    assert len(yaw_starts(aligned, TestTimeFitConfig())) == 4  # its footprint turn is one of the quarter turns
    assert len(yaw_starts(pts, TestTimeFitConfig(quarter_turns=False, footprint_starts=False))) == 1


def test_best_in_groups_keeps_the_lowest_keys_of_each_group():
    key = np.array([3.0, 1.0, 2.0, 5.0, np.inf, 0.5, 4.0])
    group = np.array([0, 0, 0, 1, 1, 2, 1])
    assert best_in_groups(key, group, 1).tolist() == [1, 5, 6]
    assert best_in_groups(key, group, 2).tolist() == [1, 2, 3, 5, 6]  # inf never kept
    assert best_in_groups(np.zeros(3), np.zeros(3, np.int64), 2).tolist() == [0, 1]  # ties: the lower index


def _close_to_best_reference(key, group, start, margin):
    """Loop reference of close_to_best."""
    out = np.zeros(len(key), bool)
    for i in range(len(key)):
        same = group == group[i]
        given = same & (start == 0) & np.isfinite(key)
        if start[i] == 0 and np.isfinite(key[i]) and given.any():
            out[i] = key[given].min() <= key[same & np.isfinite(key)].min() + margin
    return out


def test_close_to_best_keeps_the_given_start_of_near_ties_only():
    # group 0: given start 0.05 behind the best (close at 0.1); group 1: 0.5 behind (not close);
    # group 2: the given start is the best; group 3: its given start is not finite (never kept)
    key = np.array([-6.85, -6.90, -6.0, -5.0, -5.5, -4.0, -3.0, np.inf, -2.0])
    group = np.array([0, 0, 0, 1, 1, 2, 2, 3, 3])
    start = np.array([0, 3, 1, 0, 2, 0, 1, 0, 1])
    got = close_to_best(key, group, start, 0.1)
    assert got.tolist() == [True, False, False, False, False, True, False, False, False]
    assert close_to_best(key, group, start, np.inf).tolist() == [True, False, False, True, False, True, False,
                                                                 False, False]
    assert close_to_best(key, group, start, 0.0).tolist() == [False, False, False, False, False, True, False,
                                                              False, False]
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(1, 30))
        k = np.where(rng.random(n) < 0.1, np.inf, rng.normal(size=n))
        g, st, m = rng.integers(0, 5, n), rng.integers(0, 3, n), float(rng.uniform(0, 1))
        np.testing.assert_array_equal(close_to_best(k, g, st, m), _close_to_best_reference(k, g, st, m))


def test_stretch_is_zero_for_a_uniform_scale_and_known_for_swapped_proportions():
    geom = cabinet_with_back()
    batch = collate_sources([geom, geom, geom])
    p0 = batch.default_params
    uniform = torch.cat([p0[..., :3] * 1.3, p0[..., 3:] * 1.3], -1)
    swap = torch.cat([p0[..., [1, 0, 2]], p0[..., [4, 3, 5]]], -1)  # X and Y exchanged: the box turned 90°
    s = stretch(batch, torch.stack([p0[0], uniform[1], swap[2]])).numpy()
    e = (p0[0, :, :3] + p0[0, :, 3:]).amax(0) - (p0[0, :, :3] - p0[0, :, 3:]).amin(0)
    r = math.log(float(e[0]) / float(e[1]))
    np.testing.assert_allclose(s, [0.0, 0.0, 2 * r * r], atol=1e-9)
