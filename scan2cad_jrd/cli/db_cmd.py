"""`scan2cad db ...`: build, inspect and preview source databases."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from scan2cad_jrd.database.build import build_database
from scan2cad_jrd.database.ingest import IngestConfig
from scan2cad_jrd.database.report import report_path, summarize
from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.viz.contact_sheet import contact_sheet

app = typer.Typer(no_args_is_help=True)


@app.command("build")
def build(
    source: str = typer.Argument(..., help="`procedural` for the furniture generator, or a file/folder of CAD models."),
    output: Path = typer.Option(..., "--output", "-o", help="Database file to write (HDF5, e.g. DB.h5)."),
    fmt: str = typer.Option("auto", "--format", help="auto|procedural|scenes|partnet|shapenet|meshes"),
    up: str = typer.Option("z", "--up", help="The files' up axis: z or y (Y-up is rotated to Z-up)."),
    max_parts: int = typer.Option(16, "--max-parts", help="Merge the smallest parts beyond this count."),
    category: Optional[str] = typer.Option(None, "--category", help="Category of every model (default: from names)."),
    n_per_category: int = typer.Option(100, "--n-per-category", help="Generated models per category (procedural)."),
    units_scale: float = typer.Option(1.0, "--units-scale", help="File units to metres (0.001 for mm)."),
    split: str = typer.Option("auto", "--split", help="Segment meshes into components: auto (single-mesh models), always, never."),
    partnet_depth: Optional[int] = typer.Option(None, "--partnet-depth", help="PartNet hierarchy depth (default: leaves)."),
    seed: int = typer.Option(0, "--seed", help="Sampling (and generator) seed."),
) -> None:
    """Build a source database and its report (DB.report.json beside it)."""
    try:
        config = IngestConfig(up_axis=up, max_parts=max_parts, category=category, units_scale=units_scale,
                              split=split, partnet_depth=partnet_depth, seed=seed)
    except ValueError as e:
        raise InputError(str(e)) from e
    result = build_database(source, output, fmt=fmt, config=config, n_per_category=n_per_category)
    rep = result.report
    typer.echo(f"{output}: {rep.n_ok} sources ({len(rep.skipped)} skipped) in {rep.seconds:.1f} s, "
               f"checksum {rep.checksum[:16]}")
    for m in rep.skipped:
        typer.secho(f"  skipped {m.model_id}: {m.reason}", fg="yellow")
    changed = [m for m in rep.models if m.status == "ok" and m.decisions]
    typer.echo(f"  {len(changed)} model(s) changed on ingest; report: {report_path(output)}")


@app.command("info")
def info(
    database: Path = typer.Argument(..., help="Database file."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Counts, part-count histogram, categories, contacts and symmetric fraction."""
    s = summarize(SourceDatabase.open(database))
    if as_json:
        typer.echo(json.dumps(s, indent=2, sort_keys=True))
        return
    typer.echo(f"{s['path']}: {s['n_sources']} sources, {s['n_samples']} samples each, checksum {s['checksum'][:16]}")
    typer.echo("categories: " + ", ".join(f"{k} {v}" for k, v in s["categories"].items()))
    p = s["parts"]
    typer.echo(f"parts: {p['total']} (mean {p['mean']:.1f}, min {p['min']}, max {p['max']})")
    hist = s["part_count_histogram"]
    top = max(hist.values()) if hist else 1
    for k, v in hist.items():
        typer.echo(f"  {k:3d} parts | {'#' * max(1, round(40 * v / top))} {v}")
    c = s["contacts"]
    typer.echo(f"contacts: {c['total']} (mean {c['mean']:.1f} per source, {c['sources_without']} sources without)")
    typer.echo(f"symmetric: {100 * s['symmetric_fraction']:.1f}%")


@app.command("preview")
def preview(
    database: Path = typer.Argument(..., help="Database file."),
    output: Path = typer.Option(..., "--output", "-o", help="PNG contact sheet to write."),
    n: int = typer.Option(16, "--n", help="How many sources (evenly spread over the database)."),
) -> None:
    """A contact sheet of sources, one colour per part."""
    if n < 1:
        raise InputError(f"--n must be >= 1, got {n}")
    db = SourceDatabase.open(database)
    pick = np.unique(np.linspace(0, len(db) - 1, min(n, len(db))).round().astype(int))
    sources = [db.get(int(i)) for i in pick]
    labels = [f"{s.source_id} ({s.category}, {s.n_parts} parts)" for s in sources]
    contact_sheet(sources, output, labels=labels, title=f"{database.name}: {len(sources)} of {len(db)} sources")
    typer.echo(f"{output}: {len(sources)} of {len(db)} sources")
