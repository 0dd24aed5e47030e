"""Heavy resources (source database, model) loaded once per worker process.

A :class:`ResourceCache` belongs to one worker: the executors make one per process (LocalExecutor:
a documented per-process cache in :mod:`scan2cad_jrd.pipeline.executors`; Dask: a worker plugin)
and hand it to every item that worker runs. Entries are keyed by resource name, loader, file path
and the file's checksum, so a changed file is loaded again.
"""
from __future__ import annotations

import hashlib
import logging
import os
import threading
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.checksums import sha256_file

logger = logging.getLogger(__name__)


def file_checksum(path: Optional[Path]) -> str:
    """Checksum of a resource: ``"<size>:<sha256>"``; a folder hashes its sorted files; None → "default"."""
    if path is None:
        return "default"
    path = Path(path)
    if path.is_dir():
        h = hashlib.sha256()
        for p in sorted(q for q in path.rglob("*") if q.is_file()):
            h.update(str(p.relative_to(path)).encode() + b"\0" + sha256_file(p).encode())
        return "dir:" + h.hexdigest()
    if not path.is_file():
        raise InputError("resource file does not exist", path)
    return f"{path.stat().st_size}:{sha256_file(path)}"


def _loader_key(loader: Callable[..., Any]) -> str:
    return f"{getattr(loader, '__module__', '?')}:{getattr(loader, '__qualname__', repr(loader))}"


class ResourceCache:
    """Loads each (name, loader, path, checksum) once and keeps it for the life of the process.

    Thread-safe (a Dask worker may run several tasks in threads). The checksum of a path is
    recomputed only when its size or modification time changes.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: Dict[Tuple[str, str, str, str], Any] = {}
        self._sums: Dict[Tuple[str, int, int], str] = {}
        self.loads = 0

    def _checksum(self, path: Optional[Path]) -> str:
        if path is None or Path(path).is_dir():
            return file_checksum(path)
        try:
            st = os.stat(path)
        except OSError as e:
            raise InputError("resource file does not exist", path) from e
        key = (os.fspath(Path(path).resolve()), st.st_size, st.st_mtime_ns)
        if key not in self._sums:
            self._sums[key] = file_checksum(Path(path))
        return self._sums[key]

    def get(self, name: str, path: Optional[Path], loader: Callable[[Optional[Path]], Any]) -> Any:
        """``loader(path)``, cached; the first call in this process loads, later ones reuse."""
        with self._lock:
            key = (name, _loader_key(loader), "" if path is None else os.fspath(Path(path).resolve()),
                   self._checksum(path))
            if key not in self._values:
                logger.info("loading %s from %s (pid %d)", name, path or "the built-in default", os.getpid())
                self._values[key] = loader(path)
                self.loads += 1
            return self._values[key]
