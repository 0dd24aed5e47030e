"""Small stages and inputs for the pipeline tests (importable by spawned and Dask workers, since
they live in the package).

* ``copy``: read the item's ``.npy`` points and write ``scale * points + offset`` (``cloud.npz``);
  fails with InputError on a file it cannot read; for the item named in ``$S2C_TEST_KILL_ITEM``
  it writes half an output into its temp folder and then SIGKILLs its own process.
* ``stats``: summary statistics of the upstream cloud (``stats.json``); raises ``KeyboardInterrupt``
  in the middle (after writing a partial file) for the item named in ``$S2C_TEST_INTERRUPT_ITEM``.
* ``fake_retrieve``: one object per scan, a fixed source from the test database placed on the
  cloud's bounding box (``results.json``), so the real export/report stages can run.

Every actual run of a stage is logged to ``$S2C_TEST_RUNLOG`` (:mod:`scan2cad_jrd.testing.runlog`).

Also: :func:`make_registry` (these stages plus the real read/export/report stages reading the JSON
test database of :mod:`scan2cad_jrd.testing.json_database`), :func:`write_pipeline`,
:func:`make_scans` and :func:`stage_outputs`.
"""
from __future__ import annotations

import json
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.pipeline.artifacts import ResultEntry, read_cloud, write_cloud, write_results
from scan2cad_jrd.pipeline.registry import StageRegistry
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.pipeline.stages.export import ExportStage
from scan2cad_jrd.pipeline.stages.read import ReadStage
from scan2cad_jrd.pipeline.stages.report import ReportStage
from scan2cad_jrd.structures import ObjectResult, PointCloud
from scan2cad_jrd.testing.json_database import open_json_database
from scan2cad_jrd.testing.runlog import log_run


@dataclass(frozen=True)
class CopyConfig:
    scale: float = 2.0
    offset: Tuple[float, float, float] = (0.0, 0.0, 0.0)


class CopyStage(Stage):
    name = "copy"
    version = 1
    Config = CopyConfig
    kinds = frozenset({"scan"})

    def run(self, inputs: StageInputs, config: CopyConfig, workspace) -> StageResult:
        log_run(self.name, inputs.item.name)
        path = inputs.item.paths[0]
        try:
            pts = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"cannot read points ({e})", path) from e
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {pts.shape}", path)
        if os.environ.get("S2C_TEST_KILL_ITEM") == inputs.item.name:
            (workspace.dir / "cloud.npz").write_bytes(b"half written")
            os.kill(os.getpid(), signal.SIGKILL)
        if os.environ.get("S2C_TEST_EXIT_ITEM") == inputs.item.name:
            os._exit(3)  # a worker process dying mid-item
        out = write_cloud(workspace.dir / "cloud.npz",
                          PointCloud(pts * config.scale + np.asarray(config.offset), source_file=str(path)))
        return StageResult(outputs={"cloud": out}, summary={"n_points": int(len(pts))})


@dataclass(frozen=True)
class StatsConfig:
    digits: int = 6


class StatsStage(Stage):
    name = "stats"
    version = 1
    Config = StatsConfig

    def run(self, inputs: StageInputs, config: StatsConfig, workspace) -> StageResult:
        log_run(self.name, inputs.item.name)
        _, cloud_path = inputs.latest("cloud")
        pts = read_cloud(cloud_path).points
        (workspace.dir / "partial.txt").write_text("started")
        if os.environ.get("S2C_TEST_INTERRUPT_ITEM") == inputs.item.name:
            raise KeyboardInterrupt("simulated kill in the middle of a stage")
        stats = {"mean": np.round(pts.mean(0), config.digits).tolist(),
                 "min": np.round(pts.min(0), config.digits).tolist(),
                 "max": np.round(pts.max(0), config.digits).tolist()}
        out = write_json_atomic(workspace.dir / "stats.json", stats)
        return StageResult(outputs={"stats": out, "partial": workspace.dir / "partial.txt"}, summary=stats)


@dataclass(frozen=True)
class FakeRetrieveConfig:
    source_id: str = "table_01"
    stretch: float = 1.2  # the top's x half-extent is multiplied by this


class FakeRetrieveStage(Stage):
    """Places the database source (canonicalised by its bounding box) on the cloud's bounding box."""

    name = "fake_retrieve"
    version = 1
    Config = FakeRetrieveConfig
    resources = ("database",)

    def run(self, inputs: StageInputs, config: FakeRetrieveConfig, workspace) -> StageResult:
        log_run(self.name, inputs.item.name)
        db = inputs.resources.load("database", open_json_database)
        source = db.get(config.source_id)
        _, cloud_path = inputs.latest("cloud")
        cloud = read_cloud(cloud_path)
        lo, hi = cloud.points.min(0), cloud.points.max(0)
        world_from_object = np.eye(4)
        world_from_object[:3, :3] *= float(np.linalg.norm(hi - lo))
        world_from_object[:3, 3] = (lo + hi) / 2
        params = source.default_parameters()
        params[0, 3] *= config.stretch
        rel = cloud_path.relative_to(inputs.item_dir).as_posix()
        res = ObjectResult(source_id=source.source_id, part_parameters=params, world_from_object=world_from_object,
                           category=source.category, fit={"retrieval_distance": 0.125}, runners_up=["other_01"])
        out = write_results(workspace.dir / "results.json", [ResultEntry(instance=0, points=rel, result=res)])
        return StageResult(outputs={"results": out}, summary={"n_objects": 1})


class JsonExportStage(ExportStage):
    database_loader = staticmethod(open_json_database)


class JsonReportStage(ReportStage):
    database_loader = staticmethod(open_json_database)


def make_registry() -> StageRegistry:
    """copy, stats, read, fake_retrieve, export, report (export/report reading the JSON database)."""
    return StageRegistry([CopyStage, StatsStage, ReadStage, FakeRetrieveStage, JsonExportStage, JsonReportStage])


def write_pipeline(path: Path, stages, settings: Optional[dict] = None, accepts=("scan",), name: str = "test") -> Path:
    """Write a pipeline TOML (tiny writer for tables of numbers, strings, bools, lists and nested
    tables, written inline: ``filter = { voxel_size = 0.02 }``)."""

    def val(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = ["[pipeline]", f"name = {val(name)}", f"accepts = {val(list(accepts))}", f"stages = {val(list(stages))}"]
    for stage, table in (settings or {}).items():
        lines.append(f"\n[stages.{stage}]")
        lines += [f"{k} = {val(v)}" for k, v in table.items()]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def make_scans(folder: Path, n: int, seed: int = 0, bad: Tuple[int, ...] = ()) -> list:
    """n small .npy scans (item i has 50 + 10 i points); indices in ``bad`` get corrupt bytes."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"scan_{i:02d}.npy"
        if i in bad:
            p.write_bytes(b"this is not an npy file")
        else:
            np.save(p, rng.normal(size=(50 + 10 * i, 3)))
        paths.append(p)
    return paths


def stage_outputs(out_dir: Path) -> dict:
    """relative path -> bytes of every stage output file under OUT (markers, status, logs excluded)."""
    skip = {"stage.done.json", "status.json", "config.resolved.json", "run.log", "summary.json",
            "pipeline.resolved.json", "index.html"}
    return {p.relative_to(out_dir).as_posix(): p.read_bytes() for p in sorted(Path(out_dir).rglob("*"))
            if p.is_file() and p.name not in skip and not p.name.startswith(".")}
