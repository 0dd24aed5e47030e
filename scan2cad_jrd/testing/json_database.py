"""A tiny source database for tests: CAD sources as one JSON file (vertices, faces, names, labels),
opened by :func:`open_json_database` in place of the HDF5 database (``Stage.database_loader``)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.structures import CADSource, PartMesh
from scan2cad_jrd.testing.runlog import log_run


def write_test_database(path: Path, sources: Iterable[CADSource]) -> Path:
    """Write ``sources`` to the JSON file ``path`` (not atomic: a test input)."""
    data = {"sources": [{"id": s.source_id, "category": s.category,
                         "parts": [{"name": p.name, "label": p.label, "vertices": p.vertices.tolist(),
                                    "faces": p.faces.tolist()} for p in s.parts]} for s in sources]}
    Path(path).write_text(json.dumps(data))
    return Path(path)


class JsonDatabase:
    """A tiny source database for tests: ``get(id) -> CADSource``; logs its loads to the run log."""

    def __init__(self, path: Path) -> None:
        data = json.loads(Path(path).read_text())
        self.sources = {s["id"]: CADSource(s["id"], [PartMesh(np.array(p["vertices"]), np.array(p["faces"]),
                                                              name=p["name"], label=p["label"]) for p in s["parts"]],
                                           category=s["category"]) for s in data["sources"]}
        log_run("load_database", Path(path).name)

    def get(self, key: str) -> CADSource:
        return self.sources[key]


def open_json_database(path: Optional[Path]) -> JsonDatabase:
    """The JSON test database at ``path``; InputError when no path is given."""
    if path is None:
        raise InputError("the tests need an explicit --db")
    return JsonDatabase(path)
