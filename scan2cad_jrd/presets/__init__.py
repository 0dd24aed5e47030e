"""The built-in pipeline files and training presets, shipped inside the package.

* ``pipelines/<name>.toml``: the pipelines ``scan2cad run`` picks by item kind (``scan_to_cad``,
  ``photos_to_cad``, ``segmented_objects_to_cad``) or by ``--pipeline NAME``;
* ``training/<name>.toml``: the presets of ``scan2cad train NAME`` (``cpu_small``, ``paper``).

Each file holds only the values that differ from the config dataclasses' defaults. They are
package data found with :mod:`importlib.resources`, so a wheel install works from any folder. The
package must be installed as files (not zipped), as its bundled model must too.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import List

from scan2cad_jrd.errors import InputError, PathLike

PIPELINES = "pipelines"
TRAINING = "training"
_WHAT = {PIPELINES: "pipeline", TRAINING: "training preset"}


def presets_dir(kind: str) -> Path:
    """The folder of built-in files of ``kind`` (``"pipelines"`` or ``"training"``)."""
    if kind not in _WHAT:
        raise ValueError(f"kind must be one of {sorted(_WHAT)}, got {kind!r}")
    return Path(str(resources.files(__name__).joinpath(kind)))


def builtin_names(kind: str) -> List[str]:
    """The names of the built-in files of ``kind``, sorted."""
    return sorted(p.stem for p in presets_dir(kind).glob("*.toml"))


def resolve_preset(kind: str, spec: PathLike) -> Path:
    """``spec`` when it is an existing file, else the built-in file of ``kind`` called ``spec``.

    Raises InputError naming ``spec`` (and listing the built-in names) when it is neither.
    """
    p = Path(spec)
    if p.is_file():
        return p
    what = _WHAT[kind]
    if p.suffix == "" and p.parent == Path("."):
        cand = presets_dir(kind) / f"{p.name}.toml"
        if cand.is_file():
            return cand
        raise InputError(f"no {what} file and no built-in {what} called '{p.name}' "
                         f"(built-in: {', '.join(builtin_names(kind)) or 'none'})", p)
    raise InputError(f"{what} file does not exist", p)
