"""Stage ``report``: a preview PNG per object (input points | retrieved source | deformed result).

Writes ``previews/<NN>_<source>.png`` and ``previews.json`` (``{"previews": {instance: path}}``,
item-relative paths; published to ``OUT/<item>/previews.json`` for the batch's index.html).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar, Optional

import numpy as np

from scan2cad_jrd.errors import StageError
from scan2cad_jrd.export.meshes import deform_source_parts
from scan2cad_jrd.export.preview import PreviewConfig, write_preview
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.pipeline.artifacts import read_results
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.export import object_folder_name
from scan2cad_jrd.pipeline.stages.sources import run_database


@dataclass(frozen=True)
class ReportConfig:
    """panel_size : pixels per preview panel; max_points : input points drawn per object."""

    panel_size: int = 320
    max_points: int = 20000

    def __post_init__(self) -> None:
        if self.panel_size < 16 or self.max_points < 1:
            raise ValueError("panel_size must be >= 16 and max_points >= 1")


class ReportStage(Stage):
    """Preview images of every object (see the module docstring)."""

    name = "report"
    version = 1
    Config = ReportConfig
    resources = ("database", "model")
    publishes = {"previews": "previews.json"}
    database_loader: ClassVar[Optional[Callable[[Optional[Path]], object]]] = None

    def run(self, inputs: StageInputs, config: ReportConfig, workspace) -> StageResult:
        preview_config = PreviewConfig(panel_size=config.panel_size, max_points=config.max_points)
        _, results_path = inputs.latest("results")
        entries = read_results(results_path)
        if not entries:
            raise StageError(self.name, "no objects to preview", item=inputs.item.name)
        db = run_database(inputs.resources, type(self).database_loader)
        (workspace.dir / "previews").mkdir()
        previews, outputs = {}, {}
        for e in entries:
            res = e.result
            source = db.get(res.source_id)
            pts = apply_transform(np.linalg.inv(res.world_from_object), e.read_points(inputs.item_dir).points)
            title = f"deformed: {res.source_id}"
            path = write_preview(workspace.dir / "previews" / f"{object_folder_name(e.instance, res.source_id)}.png",
                                 pts, source.parts, deform_source_parts(source, res.part_parameters),
                                 preview_config, title=title)
            previews[str(e.instance)] = workspace.final_relpath(path)
            outputs[f"preview_{e.instance}"] = path
        outputs["previews"] = write_json_atomic(workspace.dir / "previews.json", {"previews": previews})
        return StageResult(outputs=outputs, summary={"n_previews": len(previews)})


def register_stages(registry) -> None:
    registry.register(ReportStage)
