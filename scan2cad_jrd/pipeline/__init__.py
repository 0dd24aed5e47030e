"""The batch pipeline: stages, pipeline files, resumable per-item workspaces, executors, runner.

Typical use::

    from scan2cad_jrd.pipeline import RunOptions, run_batch
    result = run_batch(["scans/"], "out/", options=RunOptions(resources={"database": db_path}))
    result.ok, result.summary_path, result.index_path
"""
from scan2cad_jrd.config.loader import config_from_mapping
from scan2cad_jrd.pipeline.config import Pipeline, StageSpec, config_hash, load_pipeline
from scan2cad_jrd.pipeline.executors import DaskExecutor, Executor, LocalExecutor, SerialExecutor
from scan2cad_jrd.pipeline.items import Item, discover_items
from scan2cad_jrd.pipeline.jobs import ItemJob, ItemStatus, StageStatus, run_item
from scan2cad_jrd.pipeline.registry import StageRegistry, default_registry
from scan2cad_jrd.pipeline.runner import BatchResult, RunOptions, run_batch
from scan2cad_jrd.pipeline.stage import EmptyConfig, Resources, Stage, StageInputs, StageResult, StageWorkspace
from scan2cad_jrd.pipeline.workspace import ItemWorkspace

__all__ = [
    "Stage", "StageInputs", "StageResult", "StageWorkspace", "Resources", "EmptyConfig",
    "StageRegistry", "default_registry", "Pipeline", "StageSpec", "load_pipeline", "config_from_mapping",
    "config_hash", "Item", "discover_items", "ItemWorkspace", "ItemJob", "ItemStatus", "StageStatus",
    "run_item", "Executor", "SerialExecutor", "LocalExecutor", "DaskExecutor", "RunOptions", "BatchResult",
    "run_batch",
]
