"""The stage registry: stage name → Stage class, passed around explicitly (no global state).

:func:`default_registry` builds one from the stage modules of :mod:`scan2cad_jrd.pipeline.stages`
(imported here, at the top: the stage graph is part of the import graph). Each such module defines its
stages and a ``register_stages(registry)`` function. A pipeline naming a stage the
registry does not hold fails to load with "unknown stage X (available: ...)".

Adding a stage: write its module with ``register_stages``, import it here and add it and its stage
names to :data:`KNOWN_STAGE_MODULES`.
"""
from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Dict, Iterable, List, Mapping, Optional, Tuple

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.pipeline.stage import Stage
from scan2cad_jrd.pipeline.stages import export, frontend, model, objects, read, reconstruct, report

#: module → the stage names it provides (in pipeline order).
KNOWN_STAGE_MODULES: Mapping[str, Tuple[str, ...]] = {
    "scan2cad_jrd.pipeline.stages.read": ("read",),
    "scan2cad_jrd.pipeline.stages.reconstruct": ("reconstruct",),
    "scan2cad_jrd.pipeline.stages.frontend": ("denoise", "support", "segment", "canonicalise"),
    "scan2cad_jrd.pipeline.stages.objects": ("instances",),
    "scan2cad_jrd.pipeline.stages.model": ("retrieve_deform", "pose", "refine"),
    "scan2cad_jrd.pipeline.stages.export": ("export",),
    "scan2cad_jrd.pipeline.stages.report": ("report",),
}
_MODULES: Mapping[str, ModuleType] = {m.__name__: m for m in (read, reconstruct, frontend, objects, model, export, report)}


class StageRegistry:
    """Stage name → Stage subclass.

    Picklable (classes travel by reference), so executors can hand it to worker processes.
    """

    def __init__(self, stages: Iterable[type] = ()) -> None:
        self._stages: Dict[str, type] = {}
        for s in stages:
            self.register(s)

    def register(self, stage_cls: type) -> type:
        """Add a Stage subclass (returns it, so it can be used as a decorator on a local registry)."""
        if not (isinstance(stage_cls, type) and issubclass(stage_cls, Stage)):
            raise TypeError(f"{stage_cls!r} is not a Stage subclass")
        old = self._stages.get(stage_cls.name)
        if old is not None and old is not stage_cls:
            raise ValueError(f"two stages are called '{stage_cls.name}': {old.__qualname__} and {stage_cls.__qualname__}")
        self._stages[stage_cls.name] = stage_cls
        return stage_cls

    def __contains__(self, name: object) -> bool:
        return name in self._stages

    def names(self) -> List[str]:
        """The registered stage names, sorted."""
        return sorted(self._stages)

    def get(self, name: str, pipeline_file: Optional[PathLike] = None) -> type:
        """The class of stage ``name``; InputError naming ``pipeline_file`` when there is none."""
        try:
            return self._stages[name]
        except KeyError:
            raise InputError(f"unknown stage '{name}' (available: {', '.join(self.names()) or 'none'})",
                             None if pipeline_file is None else Path(pipeline_file)) from None


def default_registry() -> StageRegistry:
    """A registry holding every stage of :data:`KNOWN_STAGE_MODULES`."""
    reg = StageRegistry()
    for module_name, names in KNOWN_STAGE_MODULES.items():
        _MODULES[module_name].register_stages(reg)
        missing = [n for n in names if n not in reg]
        if missing:
            raise RuntimeError(f"{module_name} did not register the stages {missing}")
    return reg
