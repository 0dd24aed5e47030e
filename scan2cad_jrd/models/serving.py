"""Can this model serve this database? One check, made once before a run starts any item.

:func:`check_model_serves_database` opens the model file (metadata and weights) and the database
(format, index checksum and every source's content hash), and checks that the model can work with
the database's sources: an encoder model (``source_codes = "encoder"``) serves any non-empty
database; an auto-decoder model (the paper's per-source codes) only the sources it was trained for,
with their part counts. Every failure is one :class:`~scan2cad_jrd.errors.InputError` that names
both files and says what to do (``scan2cad db adapt``, ``scan2cad train --db``).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple, Optional

from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.models.default import default_model_path
from scan2cad_jrd.models.joint_model import load_joint_model, model_source_indices


class ServingCheck(NamedTuple):
    """mode : "encoder" or "auto_decoder"; n_sources : the database's sources the model will use;
    n_database : sources in the database."""

    mode: str
    n_sources: int
    n_database: int


def _what_to_do(model: Path, db: Path) -> str:
    return (f"Adapt the model to it: `scan2cad db adapt {db} --model {model} -o ADAPTED.safetensors`; or train "
            f"a model on it: `scan2cad train cpu_small --db {db} -o OUT` (with source_codes = \"encoder\" in the "
            "preset the model serves any database)")


def check_model_serves_database(model_path: Optional[PathLike], db_path: PathLike, verify: bool = True) -> ServingCheck:
    """Check that the model file ``model_path`` (None: the bundled model) can serve the database
    file ``db_path``.

    verify : also re-hash every source of the database (finds a damaged source before any item
    runs; reads the whole file once). Returns a :class:`ServingCheck`; raises InputError naming the
    file at fault (for a mismatch: both files, and what to do).
    """
    model_path = default_model_path() if model_path is None else Path(model_path)
    db_path = Path(db_path)
    model = load_joint_model(model_path)  # InputError naming the model file when unreadable
    try:
        database = SourceDatabase.open(db_path, verify=verify)
    except InputError as e:
        raise InputError(f"{e.reason} (the source database given with model {model_path}; rebuild it with "
                         "`scan2cad db build`)", db_path) from e
    mode = "encoder" if model.encodes_sources else "auto_decoder"
    try:
        positions = model_source_indices(model_path, database)
    except InputError as e:
        raise InputError(f"cannot serve the source database {db_path}: {e.reason}. {_what_to_do(model_path, db_path)}",
                         model_path) from e
    return ServingCheck(mode, len(positions), len(database))


__all__ = ["ServingCheck", "check_model_serves_database"]
