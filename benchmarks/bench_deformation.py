"""Benchmark: chamfer throughput (fast vs plain ``torch.cdist``, same run), DO time per pair and the
deformation network's time per object; prints the numbers and writes benchmarks/results/deformation.md
(atomically).

    .venv/bin/python benchmarks/bench_deformation.py [--quick] [--threads N]

--quick uses fewer repeats and smaller batches (a smoke run). --threads sets torch's intra-op threads
(default: torch's own choice); on a loaded shared machine 1 thread is much faster for the many small
tensor ops of DO and training, because 2 OpenMP threads wait on each other when one is descheduled. The dev machine has 2 CPU cores shared
with other engineers, so absolute numbers move with their load; the ratios are measured side by side.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from scan2cad_jrd.geometry.chamfer import chamfer_cdist, chamfer_distance
from scan2cad_jrd.geometry.deform import deform_samples, params_from_raw
from scan2cad_jrd.geometry.direct_optimization import DOConfig, direct_optimize
from scan2cad_jrd.io.atomic import write_text_atomic
from scan2cad_jrd.models.deformation import DeformationConfig, DeformationNetwork, n_parts_of
from scan2cad_jrd.structures import collate_sources
from scan2cad_jrd.training.sampling import box_source_geometry

from provenance import header, machine

RESULTS = Path(__file__).resolve().parent / "results" / "deformation.md"


def _best_time(fn, repeats: int) -> float:
    """Median wall time of ``repeats`` calls after one warm-up call (seconds)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_chamfer(n: int, b_fast: int, b_plain: int, repeats: int) -> dict:
    g = torch.Generator().manual_seed(n)
    xf, yf = torch.rand(b_fast, n, 3, generator=g), torch.rand(b_fast, n, 3, generator=g)
    xp, yp = xf[:b_plain].contiguous(), yf[:b_plain].contiguous()

    def fwd_fast():
        with torch.no_grad():
            chamfer_distance(xf, yf)

    def fwd_plain():
        with torch.no_grad():
            chamfer_cdist(xp, yp)

    def fb_fast():
        x = xf.clone().requires_grad_(True)
        chamfer_distance(x, yf).sum().backward()

    def fb_plain():
        x = xp.clone().requires_grad_(True)
        chamfer_cdist(x, yp).sum().backward()

    # Interleaved rounds (each variant once per round, median over rounds), so a burst of load from
    # other users hits all variants alike.
    fns = {"fast_fwd": (fwd_fast, b_fast), "plain_fwd": (fwd_plain, b_plain),
           "fast_fb": (fb_fast, b_fast), "plain_fb": (fb_plain, b_plain)}
    times = {k: [] for k in fns}
    for f, _ in fns.values():
        f()  # warm-up
    for _ in range(repeats):
        for k, (f, _) in fns.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    r = {"points": n}
    r.update({k: b / statistics.median(times[k]) for k, (_, b) in fns.items()})
    return r


_MEMORY_PROBE = """
import resource, torch
from scan2cad_jrd.geometry.chamfer import chamfer_distance
g = torch.Generator().manual_seed(0)
x = torch.rand(64, 2048, 3, generator=g).requires_grad_(True)
y = torch.rand(64, 2048, 3, generator=g)
chamfer_distance(x[:1], y[:1]).sum().backward()  # warm-up: libraries loaded, allocator primed
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
chamfer_distance(x, y).sum().backward()
print(base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def chamfer_peak_memory_mib() -> tuple:
    """``(baseline, peak)`` resident memory (MiB) of a fresh interpreter before and after one fast chamfer
    fwd+bwd on 64 pairs of 2048 x 2048 points (the baseline already holds torch, scipy and the inputs)."""
    out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE], capture_output=True, text=True, check=True)
    base, peak = (int(v) for v in out.stdout.split())
    return base / 1024.0, peak / 1024.0  # ru_maxrss is in KiB on Linux


def _chair(seed: int, n_samples: int):
    rng = np.random.default_rng(seed)
    sw, sd, st = rng.uniform(0.18, 0.25), rng.uniform(0.18, 0.25), rng.uniform(0.02, 0.04)
    bt, bh = rng.uniform(0.02, 0.04), rng.uniform(0.15, 0.25)
    lw, lh = rng.uniform(0.04, 0.08), rng.uniform(0.12, 0.2)
    c = np.array([[0.0, 0.0, 0.0], [0.0, sd - bt, st + bh], [0.0, 0.0, -st - lh]])
    h = np.array([[sw, sd, st], [sw, bt, bh], [lw, lw, lh]])
    return box_source_geometry(c, h, n_samples, rng, symmetry_plane=np.array([1.0, 0, 0, 0], np.float32))


def bench_do(pairs: int, n_samples: int, steps: int) -> dict:
    batch = collate_sources([_chair(i, n_samples) for i in range(pairs)])
    g = torch.Generator().manual_seed(0)
    d = batch.default_params
    raw = torch.cat([0.03 * torch.randn(d[..., :3].shape, generator=g),
                     d[..., 3:] * (0.25 * torch.randn(d[..., 3:].shape, generator=g)).clamp(-0.4, 0.4)], -1)
    target = deform_samples(batch, params_from_raw(batch, raw, 1.0))
    start = chamfer_distance(deform_samples(batch, batch.default_params), target)
    cfg = DOConfig(steps=steps)
    t = time.perf_counter()
    res = direct_optimize(batch, target, cfg)
    sec = time.perf_counter() - t
    return {"pairs": pairs, "points": n_samples, "steps": steps, "s_per_pair": sec / pairs,
            "mean_steps_run": float(res.steps_run.float().mean()),
            "median_ratio": float((res.loss / start).median())}


def bench_network(batch_size: int, n_points: int, n_samples: int, k: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    sources = []
    for i in range(max(batch_size, k)):
        p = (3, 8, 16)[i % 3]
        sources.append(box_source_geometry(rng.uniform(-0.3, 0.3, (p, 3)), rng.uniform(0.05, 0.2, (p, 3)), n_samples, rng))
    net = DeformationNetwork(DeformationConfig(n_parts=n_parts_of(sources)))  # paper sizes
    ids = torch.arange(batch_size)
    batch = collate_sources(sources[:batch_size])
    tgt = torch.rand(batch_size, n_points, 3, generator=torch.Generator().manual_seed(1)) - 0.5
    net.eval()

    def infer():
        with torch.no_grad():
            net(tgt, ids, batch)

    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)

    def train_step():
        out = net(tgt, ids, batch)
        loss = chamfer_distance(out.deformed, tgt).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    t_train = _best_time(train_step, repeats)
    net.eval()
    t_infer = _best_time(infer, repeats)
    cand_ids = torch.arange(k)
    cand_batch = collate_sources(sources[:k])

    def candidates():
        with torch.no_grad():
            net.deform_candidates(tgt[0], cand_ids, cand_batch)

    t_cand = _best_time(candidates, repeats)
    return {"batch": batch_size, "points": n_points, "samples": n_samples, "k": k,
            "infer_ms_per_object": 1e3 * t_infer / batch_size, "train_ms_per_object": 1e3 * t_train / batch_size,
            "candidates_ms": 1e3 * t_cand}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller batches")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = "quick" if args.quick else "default"
    repeats = 1 if args.quick else 3
    load0 = os.getloadavg()[0]
    note = ("NOTE: 2-core dev machine shared with up to 7 other engineers; absolute numbers move with their "
            "load, ratios are measured side by side in this run.")
    print(note)
    print(machine(("torch",)), f"load average at start {load0:.1f}")

    # First, while this process is still small: a child's ru_maxrss starts at its parent's size.
    mem_base, mem_peak = chamfer_peak_memory_mib()
    print(f"chamfer memory, 64 pairs of 2048 x 2048 points, fwd+bwd: process peak {mem_peak:.0f} MiB "
          f"(baseline {mem_base:.0f} MiB)")
    cham = []
    for n in (1024, 2048):
        r = bench_chamfer(n, b_fast=16 if args.quick else 64, b_plain=4 if args.quick else 16,
                          repeats=1 if args.quick else 5)
        cham.append(r)
        print(f"chamfer N=M={n}: fast fwd {r['fast_fwd']:.0f} pairs/s vs plain {r['plain_fwd']:.1f} "
              f"(x{r['fast_fwd'] / r['plain_fwd']:.1f}); fwd+bwd {r['fast_fb']:.0f} vs {r['plain_fb']:.1f} "
              f"(x{r['fast_fb'] / r['plain_fb']:.1f})")
    do = bench_do(pairs=8 if args.quick else 32, n_samples=1024, steps=100 if args.quick else 300)
    print(f"DO: {do['pairs']} pairs, {do['points']} points, <= {do['steps']} steps: {do['s_per_pair']:.3f} s/pair "
          f"(mean steps run {do['mean_steps_run']:.0f}, median final/initial chamfer {do['median_ratio']:.2e})")
    net = bench_network(batch_size=8 if args.quick else 32, n_points=2048, n_samples=2048, k=50,
                        repeats=repeats)
    print(f"network (paper sizes): inference {net['infer_ms_per_object']:.1f} ms/object, training step "
          f"{net['train_ms_per_object']:.1f} ms/object (batch {net['batch']}, {net['points']} target points, "
          f"{net['samples']} source samples); one target x {net['k']} candidates {net['candidates_ms']:.0f} ms")
    load1 = os.getloadavg()[0]

    lines = header("Deformation benchmarks (chamfer, DO, network)", script=__file__, argv=argv, preset=preset,
                   libraries=("torch",), notes=[f"load average: {load0:.1f} at start, {load1:.1f} at the end. {note}"])
    lines += [
        "## Chamfer distance (pairs/s, higher is better; fast = KD-tree indices + matched-pair recompute)",
        "",
        "| points | fast fwd | plain cdist fwd | ratio | fast fwd+bwd | plain cdist fwd+bwd | ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in cham:
        lines.append(f"| {r['points']} | {r['fast_fwd']:.0f} | {r['plain_fwd']:.1f} | {r['fast_fwd'] / r['plain_fwd']:.1f}x "
                     f"| {r['fast_fb']:.0f} | {r['plain_fb']:.1f} | {r['fast_fb'] / r['plain_fb']:.1f}x |")
    lines += [
        "",
        f"Memory of one fast chamfer forward+backward on 64 pairs of 2048 x 2048 points: whole-process peak "
        f"**{mem_peak:.0f} MiB** (baseline with torch, scipy and the inputs loaded: {mem_base:.0f} MiB); a plain "
        f"full-matrix chamfer holds 64 x 2048 x 2048 floats = 1 GiB per distance matrix.",
        "",
        "## Direct optimisation",
        "",
        f"{do['pairs']} chair-like 3-part sources, {do['points']} samples, targets = known random deformations; "
        f"Adam, at most {do['steps']} steps, per-pair early stopping: **{do['s_per_pair']:.3f} s per pair** "
        f"(mean steps run {do['mean_steps_run']:.0f}; median final/initial chamfer {do['median_ratio']:.2e}).",
        "",
        "## Deformation network (paper sizes: PointNet 64-128-1024 → 256, codes 256/256/32, MLP 512-256-6)",
        "",
        f"- inference: **{net['infer_ms_per_object']:.1f} ms per object** (batch {net['batch']}, {net['points']} target "
        f"points, {net['samples']} source samples, sources with 3/8/16 parts)",
        f"- training step (forward + chamfer + backward + Adam): {net['train_ms_per_object']:.1f} ms per object",
        f"- one target against {net['k']} candidate sources (target encoded once): {net['candidates_ms']:.0f} ms",
        "",
    ]
    write_text_atomic(RESULTS, "\n".join(lines))
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
