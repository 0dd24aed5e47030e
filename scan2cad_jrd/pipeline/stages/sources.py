"""The run's model and source database, as the model, export and report stages load them.

* ``model``: ``--model``, else the bundled model (:func:`~scan2cad_jrd.models.loading.load_model`);
* ``database``: ``--db`` when given, else the database the model records (the bundled model's is
  the default procedural database; :mod:`scan2cad_jrd.models.database_record`), loaded from the
  model file's record and cached under it.

Both are loaded once per worker process (:class:`~scan2cad_jrd.pipeline.stage.Resources`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.models.loading import LoadedModel, load_model, recorded_database
from scan2cad_jrd.pipeline.stage import Resources


def run_model(resources: Resources) -> LoadedModel:
    """The run's model (``--model``, else the bundled one)."""
    return resources.load("model", load_model)


def run_database(resources: Resources, loader: Optional[Callable[[Optional[Path]], object]] = None):
    """The run's source database: ``loader(--db)`` when a loader is given (a stage serving sources
    from elsewhere), else ``--db`` when given, else the database the model (``--model`` or the
    bundled one) was trained with."""
    if loader is not None:
        return resources.load("database", loader)
    if resources.path("database") is not None:
        return resources.load("database", SourceDatabase.open)
    return resources.load("database", recorded_database, from_resource="model")


__all__ = ["run_model", "run_database"]
