"""The bundled default model.

``scan2cad_jrd/assets/default_model.safetensors`` was trained by

    scan2cad train cpu_small -o runs/cpu_small

(see ``assets/default_model.json`` for the resolved recipe, timings and the command) on the default
procedural database (``database.default_database()`` with the recipe's ``n_per_category`` and seed),
which its metadata records (:mod:`scan2cad_jrd.models.database_record`) and which is rebuilt
deterministically on first use and cached. Load it with :func:`scan2cad_jrd.models.loading.load_model`.
"""
from __future__ import annotations

from pathlib import Path

from scan2cad_jrd.errors import InputError

ASSETS = Path(__file__).resolve().parents[1] / "assets"
DEFAULT_MODEL = ASSETS / "default_model.safetensors"


def default_model_path() -> Path:
    """Path of the bundled model (InputError when the package was installed without it)."""
    if not DEFAULT_MODEL.is_file():
        raise InputError("the bundled default model is missing from the package; train one with "
                         "`scan2cad train cpu_small -o DIR` and pass --model DIR/model.safetensors", DEFAULT_MODEL)
    return DEFAULT_MODEL
