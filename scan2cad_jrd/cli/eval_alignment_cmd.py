"""`scan2cad eval-alignment RESULT ANNOTATION`: Scan2CAD's alignment accuracy of a result file."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.export.alignment_accuracy import AlignmentConfig, evaluate_alignment_files, format_report
from scan2cad_jrd.io.atomic import write_json_atomic


def eval_alignment(
    result: Path = typer.Argument(..., help="Predicted alignments in Scan2CAD's format (e.g. OUT/<item>/scan2cad.json)."),
    annotation: Path = typer.Argument(..., help="Annotated alignments in the same format (e.g. Scan2CAD's full_annotations.json)."),
    translation: float = typer.Option(0.2, "--translation", help="Translation threshold, metres (Scan2CAD: 0.2)."),
    rotation: float = typer.Option(20.0, "--rotation", help="Rotation threshold, degrees, modulo symmetry (Scan2CAD: 20)."),
    scale: float = typer.Option(20.0, "--scale", help="Scale threshold, percent (Scan2CAD: 20)."),
    same_cad: bool = typer.Option(False, "--same-cad", help="Count only predictions whose CAD model is in the annotated scan (the benchmark's rule)."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Also write the full report as JSON."),
) -> None:
    """Scan2CAD alignment accuracy: a prediction aligns an annotated model of its category within
    the translation, rotation and scale thresholds; prints the instance and class accuracy and the
    models that did not align. Exit code 0 whatever the accuracy.

    Example: scan2cad eval-alignment out/room_000/scan2cad.json rooms/room_000.scan2cad.json
    """

    try:
        config = AlignmentConfig(translation_m=translation, rotation_deg=rotation, scale_percent=scale,
                                 same_cad=same_cad)
    except ValueError as e:
        raise InputError(str(e)) from e
    report = evaluate_alignment_files(result, annotation, config)
    typer.echo(format_report(report))
    if output is not None:
        write_json_atomic(output, report.to_json())
        typer.echo(f"wrote {output}")
    else:
        typer.echo(json.dumps({"instance_accuracy": report.instance_accuracy, "class_accuracy": report.class_accuracy}))
