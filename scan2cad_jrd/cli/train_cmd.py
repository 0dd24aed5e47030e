"""`scan2cad train`: run a training preset (built-in ``scan2cad_jrd/presets/training/<name>.toml`` or a
TOML file) end to end, on the default procedural database or on any built one (``--db``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional

import typer

from scan2cad_jrd.cli.flags import nest
from scan2cad_jrd.config.loader import merge_tables
from scan2cad_jrd.training.recipe import load_recipe, run_recipe

#: options that override preset values (None: the preset's): option -> the fields it sets
OVERRIDE_FIELDS = {"steps": ("joint.steps",), "seed": ("joint.seed",), "device": ("joint.device", "pretrain.device"),
                   "db": ("data.database",)}


def preset_overrides(params: Mapping[str, Any]) -> dict:
    """The nested table of preset values that the given options (not None) override (a file
    option as its absolute path)."""
    values = {k: str(Path(v).resolve()) if isinstance(v, Path) else v for k, v in params.items()}
    out: dict = {}
    for option, paths in OVERRIDE_FIELDS.items():
        if values.get(option) is not None:
            for path in paths:
                out = merge_tables(out, nest({option: path}, values))
    return out


def train(
    ctx: typer.Context,
    preset: str = typer.Argument("cpu_small", help="Built-in preset name (cpu_small, paper) or a TOML file."),
    out: Path = typer.Option(..., "-o", "--out", help="Output folder (model.safetensors, logs, resolved config)."),
    device: Optional[str] = typer.Option(None, help="cpu or cuda (overrides the preset)."),
    steps: Optional[int] = typer.Option(None, help="Joint-training steps (overrides the preset)."),
    seed: Optional[int] = typer.Option(None, help="Seed of the joint training (overrides the preset)."),
    db: Optional[Path] = typer.Option(
        None, "--db", help="Train on this built database (`scan2cad db build`; overrides the preset's data.database): "
        "a share of its sources is held out as targets, with generated shapes."),
    cache: Optional[Path] = typer.Option(None, help="Cache folder for the default database."),
    init_deformation: Optional[Path] = typer.Option(
        None, help="Start from this DF-pre-trained deformation (deformation_df.safetensors of an earlier run) "
        "instead of pre-training."),
) -> None:
    """Train the joint retrieval + deformation model: DF pre-training, then joint training.

    The preset key ``source_codes = "encoder"`` trains a source encoder instead of per-source codes:
    the model then serves any database."""
    recipe = load_recipe(preset, preset_overrides(ctx.params))
    res = run_recipe(recipe, out, cache_dir=cache, init_deformation=init_deformation)
    typer.echo(f"model: {res.model_path}")
    typer.echo("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in res.seconds.items()))
