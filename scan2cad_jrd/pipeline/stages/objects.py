"""Per-object files of an item, and stage ``instances``: objects that the input already separates.

:func:`write_object_clouds` writes one cloud NPZ per object plus ``objects.json`` (the ``objects``
artifact of :mod:`scan2cad_jrd.pipeline.artifacts`); the segment stage and ``instances`` share it.

Stage ``instances`` (pipeline ``segmented_objects_to_cad``) takes the objects as given:

* ``objects`` items (a folder with one point file per object): the objects the read stage wrote,
  checked (too few points → dropped with a warning);
* ``scan`` items (one file whose points carry an instance attribute, e.g. a PLY with an integer
  ``instance`` vertex property): one object per label value >= 0.

No denoising, support removal or clustering happens; an input without any usable object fails
with a StageError ("no object found").
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from scan2cad_jrd.errors import InputError, StageError
from scan2cad_jrd.frontend.segment import instances_from_attribute
from scan2cad_jrd.pipeline.artifacts import ObjectEntry, read_cloud, read_objects, write_cloud, write_objects
from scan2cad_jrd.pipeline.stage import Stage, StageInputs, StageResult
from scan2cad_jrd.structures import PointCloud

OBJECTS_DIR = "objects"
OBJECTS_FILE = "objects.json"


def write_object_clouds(workspace, cloud: PointCloud, instances: Sequence[np.ndarray], ids: Sequence[int],
                        categories: Optional[Sequence[Optional[str]]] = None) -> Path:
    """Write ``objects/<NN>.npz`` (``cloud.select(instances[i])``, same frame) for every object and
    ``objects.json`` into ``workspace.dir``; returns the path of ``objects.json``.

    instances : per object, (K_i,) int64 indices into ``cloud``; ids : per object, its instance id
    (unique); categories : optional per-object category hints.
    """
    if len(instances) != len(ids):
        raise ValueError(f"{len(instances)} instances but {len(ids)} ids")
    folder = workspace.dir / OBJECTS_DIR
    folder.mkdir(exist_ok=True)
    entries = []
    for i, (idx, inst) in enumerate(zip(instances, ids)):
        path = write_cloud(folder / f"{int(inst):02d}.npz", cloud.select(np.asarray(idx, np.int64)))
        cat = None if categories is None else categories[i]
        entries.append(ObjectEntry(instance=int(inst), points=workspace.final_relpath(path), category=cat))
    return write_objects(workspace.dir / OBJECTS_FILE, entries)


@dataclass(frozen=True)
class InstancesConfig:
    """attribute : the per-point integer attribute holding instance labels (scan items; values < 0
    are unlabelled); min_points : objects with fewer points are dropped (with a warning)."""

    attribute: str = "instance"
    min_points: int = 30

    def __post_init__(self) -> None:
        if not self.attribute.isidentifier():
            raise ValueError(f"attribute must be an identifier, got {self.attribute!r}")
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")


def _no_object(stage: str, item: str, warnings: List[str]) -> StageError:
    why = "; ".join(warnings[:3])
    return StageError(stage, "no object found" + (f" ({why})" if why else ""), item=item)


class InstancesStage(Stage):
    """Objects given by the input itself (see the module docstring)."""

    name = "instances"
    version = 1
    Config = InstancesConfig
    kinds = frozenset({"scan", "objects"})

    def run(self, inputs: StageInputs, config: InstancesConfig, workspace) -> StageResult:
        item = inputs.item
        warnings: List[str] = []
        if item.kind == "objects":
            _, objects_path = inputs.latest("objects")
            kept, counts = [], {}
            for e in read_objects(objects_path):
                n = len(e.read_points(inputs.item_dir))
                if n < config.min_points:
                    warnings.append(f"object {e.instance} ({e.points}) has {n} points (< min_points "
                                    f"{config.min_points}): dropped")
                    continue
                kept.append(e)
                counts[str(e.instance)] = n
            if not kept:
                raise _no_object(self.name, item.name, warnings)
            out = write_objects(workspace.dir / OBJECTS_FILE, kept)
        else:
            _, cloud_path = inputs.latest("cloud")
            cloud = read_cloud(cloud_path)
            if config.attribute not in cloud.attributes:
                raise InputError(f"the scan has no per-point attribute {config.attribute!r} (has "
                                 f"{sorted(cloud.attributes) or 'none'}); run pipeline scan_to_cad to "
                                 "segment it instead", item.root)
            seg = instances_from_attribute(cloud, config.attribute)
            warnings += seg.warnings
            instances, ids = [], []
            for idx, inst in zip(seg.instances, seg.ids):
                if len(idx) < config.min_points:
                    warnings.append(f"instance {inst} has {len(idx)} points (< min_points {config.min_points}): dropped")
                    continue
                instances.append(idx)
                ids.append(inst)
            if not instances:
                raise _no_object(self.name, item.name, warnings)
            out = write_object_clouds(workspace, cloud, instances, ids)
            counts = {str(i): int(len(x)) for i, x in zip(ids, instances)}
        summary: Dict[str, object] = {"n_objects": len(counts), "n_points": counts, "warnings": warnings}
        return StageResult(outputs={"objects": out}, summary=summary)


def register_stages(registry) -> None:
    registry.register(InstancesStage)
