"""`scan2cad demo [-o OUT]`: a synthetic room scan through the whole pipeline, scored against its truth."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from scan2cad_jrd.cli.errors import record_traceback
from scan2cad_jrd.cli.flags import config_from_flags
from scan2cad_jrd.demo import DemoConfig, run_demo
from scan2cad_jrd.errors import Scan2CADError
from scan2cad_jrd.pipeline.outputs import LOG_NAME
from scan2cad_jrd.pipeline.preflight import check_resources

#: options that set :class:`~scan2cad_jrd.demo.DemoConfig` fields
FLAG_FIELDS = {"seed": "seed", "n_objects": "n_objects", "workers": "workers", "progress": "progress"}

app = typer.Typer(no_args_is_help=True)


def _fmt(v: Optional[float]) -> str:
    return "-" if v is None or v != v else f"{v:.3f}"


@app.command("demo")
def demo(
    ctx: typer.Context,
    out: Path = typer.Option(Path("demo_out"), "--out", "-o", help="Output folder (created)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the generated room."),
    model: Optional[Path] = typer.Option(None, "--model", help="Model checkpoint (default: the bundled one)."),
    db: Optional[Path] = typer.Option(None, "--db", help="Source database (default: the one the model was "
                                      "trained with, as its file records)."),
    n_objects: int = typer.Option(3, "--objects", help="Furniture pieces in the room."),
    workers: int = typer.Option(1, "--workers", "-j", help="Pipeline worker processes."),
    progress: bool = typer.Option(False, "--progress/--no-progress", help="Show progress bars."),
) -> None:
    """Generate a small room, scan it with a virtual depth sensor, run scan_to_cad on the scan and
    print where the results and the report (index.html) are. Exit code 1 when the pipeline failed."""
    check_resources(database=db, model=model)  # before the room is generated
    try:
        res = run_demo(out, config_from_flags(DemoConfig, FLAG_FIELDS, ctx.params),
                       model=model, database=db)
    except Scan2CADError:
        raise  # already one line naming the file
    except Exception as e:  # an OS error or a bug: its traceback goes to OUT/run.log
        record_traceback(out / LOG_NAME, e)
        raise
    ev = res.evaluation
    table = Table(title=f"scan2cad demo: {ev.n_found}/{ev.n_truth} objects found ({ev.n_visible} visible), "
                        f"{ev.n_spurious} spurious")
    for col in ("truth", "found as", "source", "chamfer mesh ×1e-2", "chamfer Poisson ×1e-2"):
        table.add_column(col)
    for o in ev.objects:
        table.add_row(f"#{o.truth_instance} {o.truth_category}", f"#{o.instance} {o.category}" if o.found else "missed",
                      o.source_id or "-", _fmt(o.chamfer_mesh_e2 if o.found else None),
                      _fmt(o.chamfer_poisson_e2 if o.found else None))
    Console().print(table)
    typer.echo(f"scan:       {res.scan}")
    typer.echo(f"results:    {res.out_dir / 'demo_room' / 'result.json'}")
    typer.echo(f"evaluation: {res.evaluation_path}")
    if res.batch.index_path is not None:
        typer.echo(f"report:     {res.batch.index_path}")
    if not res.batch.ok:
        raise typer.Exit(code=1)
