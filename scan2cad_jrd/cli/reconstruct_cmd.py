"""`scan2cad reconstruct PHOTOS -o OUT`: photos -> point cloud with COLMAP (pycolmap, CPU)."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

from scan2cad_jrd.errors import InputError


def _quiet_colmap_unless_verbose() -> None:
    """COLMAP logs every step at INFO through glog; the CLI shows it only with ``--verbose``."""
    try:
        import pycolmap
    except ImportError:
        return  # reconstruct() raises DependencyError with the install hint
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        pycolmap.logging.minloglevel = 1  # warnings and errors


def reconstruct_command(
    photos: Path = typer.Argument(..., help="Folder of photos (.jpg/.png/...; an optional K.txt)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (database.db, sparse/0, points_*.ply, report.json)."),
    sparse_only: bool = typer.Option(False, "--sparse-only", help="Skip the CPU densification."),
    max_image_size: int = typer.Option(1600, "--max-image-size", help="Long side (pixels) for feature extraction."),
    max_features: int = typer.Option(4096, "--max-features", help="SIFT features per image."),
    matcher: str = typer.Option("auto", "--matcher", help="auto | exhaustive | sequential."),
    intrinsics: Optional[Path] = typer.Option(None, "--intrinsics", help="K.txt (3x3) to fix the camera."),
    threads: int = typer.Option(-1, "--threads", help="CPU threads for COLMAP (-1: all cores)."),
    no_reuse: bool = typer.Option(False, "--no-reuse", help="Run SfM even when a sparse/0 model exists."),
    skip_unreadable: bool = typer.Option(False, "--skip-unreadable", help="Leave unreadable photos out instead of failing."),
    dense_image_size: int = typer.Option(640, "--dense-image-size", help="Long side (pixels) for the stereo densification."),
) -> None:
    """Reconstruct a photo folder and print the registration report."""
    from scan2cad_jrd.photos import DenseConfig, ReconstructConfig, reconstruct

    _quiet_colmap_unless_verbose()
    if intrinsics is not None and not intrinsics.is_file():
        raise InputError("intrinsics file not found", intrinsics)
    config = ReconstructConfig(
        max_image_size=max_image_size,
        max_features=max_features,
        num_threads=threads,
        matcher=matcher,
        intrinsics_file=None if intrinsics is None else str(intrinsics),
        reuse_existing=not no_reuse,
        densify=not sparse_only,
        dense=DenseConfig(max_image_size=dense_image_size),
        skip_unreadable=skip_unreadable,
    )
    result = reconstruct(photos, out, config)
    typer.echo(result.report.summary())
    if result.gravity is not None:
        g = result.gravity
        typer.echo(f"gravity: {g.method}" + ("" if g.floor_plane is None else f", floor {g.floor_inliers} points")
                   + f", scale {'known' if g.scale_known else 'unknown'}")
    names = ["points_sparse.ply"] + (["points_dense.ply"] if result.dense_cloud is not None else [])
    typer.echo(f"wrote {out}: database.db, sparse/0, {', '.join(names)}, report.json")
