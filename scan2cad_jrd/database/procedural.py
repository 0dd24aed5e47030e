"""The procedural ingest source: models made by the furniture generator
(:mod:`scan2cad_jrd.synth.furniture`), one source among the file layouts of :mod:`.ingest`.

The only module of :mod:`scan2cad_jrd.database` that uses the generator: it makes the sources and
states the generator's version (part of every cache key and build config of a procedural database).
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import List, Optional, Sequence

from scan2cad_jrd.structures.cad_source import CADSource
from scan2cad_jrd.synth import furniture


def generator_version() -> str:
    """The furniture generator's version: its ``GENERATOR_VERSION`` plus a hash of its source files,
    so any change to the generator changes the key."""
    declared = furniture.GENERATOR_VERSION
    h = hashlib.sha256()
    folder = Path(furniture.__file__).parent
    for f in sorted(folder.rglob("*.py")):
        h.update(f.relative_to(folder).as_posix().encode())
        h.update(f.read_bytes())
    return f"{declared}+{h.hexdigest()[:12]}"


def procedural_sources(
    categories: Optional[Sequence[str]] = None, n_per_category: int = 100, seed: int = 0
) -> List[CADSource]:
    """``n_per_category`` generated models of each of ``categories`` (default: every generator
    category) from :func:`scan2cad_jrd.synth.furniture.generate_many` (deterministic in ``seed``)."""
    cats = list(categories) if categories else list(furniture.CATEGORIES)
    return list(furniture.generate_many(cats, n_per_category, seed))


__all__ = ["generator_version", "procedural_sources"]
