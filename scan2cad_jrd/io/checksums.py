"""SHA-256 of a file's bytes: the one implementation, used by the data manifests
(:mod:`scan2cad_jrd.io.manifests`) and the pipeline's input and resource fingerprints.

``hashlib.file_digest`` (Python 3.11) reads the file in blocks itself, so large files never sit in
memory whole.
"""
from __future__ import annotations

import hashlib

from scan2cad_jrd.errors import InputError, PathLike


def sha256_file(path: PathLike) -> str:
    """Hex SHA-256 digest (64 lower-case characters) of the file at ``path``.

    Raises InputError naming the file when it cannot be opened or read.
    """
    try:
        with open(path, "rb") as f:
            return hashlib.file_digest(f, "sha256").hexdigest()
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror or e})", path) from e
