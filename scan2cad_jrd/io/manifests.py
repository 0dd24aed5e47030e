"""Data manifests: a JSON list of a data folder's files with sizes and SHA-256 digests.

A manifest names where its folder lives (an environment variable, a default relative to the
repository, a sub-folder) instead of an absolute path, so the same file verifies the shared data on
every machine. The schema is documented in ``data_manifests/SCHEMA.md``::

    {"schema": "scan2cad-manifest/1", "name": ..., "description": ...,
     "root": {"env": "SCAN2CAD_SHARED", "default": "../shared", "subdir": "data/cad/ikea"},
     "pattern": "**/*", "files": [{"path": ..., "size": ..., "sha256": ...}],
     "license": ..., "source": ...}
"""
from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Dict, List, NamedTuple, Optional, Tuple

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.io.atomic import write_json_atomic
from scan2cad_jrd.io.checksums import sha256_file

log = logging.getLogger(__name__)

SCHEMA = "scan2cad-manifest/1"
REPO_ROOT = Path(__file__).resolve().parents[2]
_SHA_RE = re.compile(r"^[0-9a-f]{64}$")


class ManifestFile(NamedTuple):
    """One listed file: ``path`` (POSIX, relative to the root), ``size`` in bytes, ``sha256`` hex digest."""

    path: str
    size: int
    sha256: str


@dataclass(frozen=True)
class ManifestRoot:
    """Where the folder lives: ``$env`` if set, else ``default`` (relative to the repository when
    not absolute); ``subdir`` is appended to either. ``env`` may be None (no variable)."""

    env: Optional[str] = "SCAN2CAD_SHARED"
    default: str = "../shared"
    subdir: str = ""


@dataclass(frozen=True)
class Manifest:
    """A parsed manifest (see the module docstring for the JSON layout)."""

    name: str
    files: Tuple[ManifestFile, ...]
    root: ManifestRoot = field(default_factory=ManifestRoot)
    description: str = ""
    license: str = ""
    source: str = ""
    pattern: str = "**/*"

    def to_json(self) -> Dict:
        return {
            "schema": SCHEMA,
            "name": self.name,
            "description": self.description,
            "root": {"env": self.root.env, "default": self.root.default, "subdir": self.root.subdir},
            "pattern": self.pattern,
            "files": [f._asdict() for f in self.files],
            "license": self.license,
            "source": self.source,
        }

    @property
    def total_bytes(self) -> int:
        return sum(f.size for f in self.files)


class FileProblem(NamedTuple):
    """A listed file that no longer matches: its path and what differs."""

    path: str
    reason: str


@dataclass(frozen=True)
class VerifyReport:
    """Result of :func:`verify_manifest`.

    ok : number of listed files that match; missing : listed files not found;
    changed : listed files whose size or SHA-256 differ; unexpected : files under the root that
    match the manifest's pattern but are not listed (reported, not a failure).
    """

    name: str
    root: Path
    ok: int
    missing: Tuple[str, ...]
    changed: Tuple[FileProblem, ...]
    unexpected: Tuple[str, ...]

    @property
    def passed(self) -> bool:
        """True when no listed file is missing or changed."""
        return not self.missing and not self.changed

    def lines(self) -> List[str]:
        """A human-readable report, one line per problem after a summary line."""
        total = self.ok + len(self.missing) + len(self.changed)
        status = "OK" if self.passed else "FAILED"
        out = [
            f"{self.name}: {status}: {self.ok}/{total} files match, {len(self.missing)} missing, "
            f"{len(self.changed)} changed, {len(self.unexpected)} unexpected (root {self.root})"
        ]
        out += [f"  missing     {p}" for p in self.missing]
        out += [f"  changed     {c.path} ({c.reason})" for c in self.changed]
        out += [f"  unexpected  {p}" for p in self.unexpected]
        return out


# ----------------------------------------------------------------------------------------- helpers


def _list_files(root: Path, pattern: str, exclude: Optional[Path] = None) -> List[str]:
    """POSIX paths (relative to ``root``, sorted) of regular files matching ``pattern``; hidden
    files and folders (a name starting with ".") are skipped."""
    out = []
    ex = exclude.resolve() if exclude is not None else None
    for p in root.glob(pattern):
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        if ex is not None and p.resolve() == ex:
            continue
        out.append(rel.as_posix())
    return sorted(out)


def _check_rel_path(path: str, manifest_path: Path) -> str:
    pp = PurePosixPath(path)
    if not path or pp.is_absolute() or ".." in pp.parts or "\\" in path:
        raise InputError(f"file path {path!r} must be relative, POSIX, without '..'", manifest_path)
    return pp.as_posix()


def _check_pattern(pattern: str, where: Path) -> str:
    """``pattern`` when it is a glob relative to the data folder; InputError naming ``where`` if not."""
    pp = PurePosixPath(pattern)
    if not pattern or pp.is_absolute() or PureWindowsPath(pattern).drive or ".." in pp.parts:
        raise InputError(f"pattern {pattern!r} must be a glob relative to the data folder (e.g. '**/*'), "
                         "without '..'", where)
    return pattern


def _text(doc: Dict, key: str, path: Path, required: bool = False) -> str:
    v = doc.get(key, None)
    if v is None:
        if required:
            raise InputError(f"manifest lacks the {key!r} field", path)
        return ""
    if not isinstance(v, str):
        raise InputError(f"manifest field {key!r} must be a string, got {type(v).__name__}", path)
    return v


def load_manifest(path: PathLike) -> Manifest:
    """Read and validate a manifest JSON file; InputError naming the file on any problem."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such manifest file" if not p.exists() else "is not a file", p)
    try:
        doc = json.loads(p.read_text("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"not valid JSON ({e})", p) from e
    if not isinstance(doc, dict):
        raise InputError(f"a manifest must be a JSON object, got {type(doc).__name__}", p)
    if doc.get("schema") != SCHEMA:
        raise InputError(f"unknown manifest schema {doc.get('schema')!r} (expected {SCHEMA!r})", p)
    r = doc.get("root", {})
    if not isinstance(r, dict):
        raise InputError("manifest 'root' must be an object", p)
    env = r.get("env")
    if env is not None and not isinstance(env, str):
        raise InputError("manifest root.env must be a string or null", p)
    root = ManifestRoot(env=env, default=str(r.get("default", "../shared")), subdir=str(r.get("subdir", "") or ""))
    if root.subdir:
        _check_rel_path(root.subdir, p)
    files = doc.get("files")
    if not isinstance(files, list):
        raise InputError("manifest 'files' must be a list", p)
    entries = []
    for i, f in enumerate(files):
        try:
            raw_path, size, sha = str(f["path"]), int(f["size"]), str(f["sha256"]).lower()
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"files[{i}] needs 'path', integer 'size' and 'sha256' ({e})", p) from e
        try:
            entry = ManifestFile(_check_rel_path(raw_path, p), size, sha)
        except InputError as e:
            raise InputError(f"files[{i}]: {e.reason}", p) from None
        if entry.size < 0 or not _SHA_RE.match(entry.sha256):
            raise InputError(f"files[{i}] ({entry.path}): bad size or sha256", p)
        entries.append(entry)
    if len({e.path for e in entries}) != len(entries):
        raise InputError("manifest lists a file more than once", p)
    return Manifest(
        name=_text(doc, "name", p, required=True),
        files=tuple(entries),
        root=root,
        description=_text(doc, "description", p),
        license=_text(doc, "license", p),
        source=_text(doc, "source", p),
        pattern=_check_pattern(_text(doc, "pattern", p) or "**/*", p),
    )


def resolve_root(manifest: Manifest, override: Optional[PathLike] = None) -> Path:
    """The folder a manifest's paths are relative to.

    Precedence: ``override`` (a CLI flag) > ``$<root.env>`` > ``root.default`` (relative to the
    repository). The env var and the default name the base folder, to which ``root.subdir`` is
    appended. ``override`` may be either the base folder (when ``override/subdir`` is a folder)
    or the data folder itself (anything else, e.g. a copy of just that folder).
    """
    sub = manifest.root.subdir
    if override is not None:
        base = Path(override)
        return base / sub if sub and (base / sub).is_dir() else base
    env = manifest.root.env
    if env and os.environ.get(env):
        base = Path(os.environ[env])
    else:
        base = Path(manifest.root.default)
        if not base.is_absolute():
            base = (REPO_ROOT / base).resolve()
    return base / sub if sub else base


def _infer_root(root: Path, env: Optional[str], default: str) -> ManifestRoot:
    """Describe ``root`` as base + subdir when it lies under the env/default base, else absolutely."""
    base = Path(os.environ[env]) if env and os.environ.get(env) else Path(default)
    if not base.is_absolute():
        base = REPO_ROOT / base
    try:
        sub = root.resolve().relative_to(base.resolve()).as_posix()
        return ManifestRoot(env=env, default=default, subdir="" if sub == "." else sub)
    except ValueError:
        return ManifestRoot(env=None, default=str(root.resolve()), subdir="")


# ------------------------------------------------------------------------------------ public API


def build_manifest(
    root: PathLike,
    name: str,
    *,
    description: str = "",
    license: str = "",
    source: str = "",
    pattern: str = "**/*",
    env: Optional[str] = "SCAN2CAD_SHARED",
    default: str = "../shared",
    subdir: Optional[str] = None,
    exclude: Optional[PathLike] = None,
) -> Manifest:
    """Hash every file under ``root`` matching ``pattern`` (hidden files skipped) into a Manifest.

    subdir : the folder relative to the env/default base; None infers it from where ``root`` lies
    (a root outside the base is recorded by its absolute path with no env variable).
    """
    r = Path(root)
    if not r.is_dir():
        raise InputError("manifest root is not a folder" if r.exists() else "manifest root does not exist", r)
    _check_pattern(pattern, r)
    if not name:
        raise ValueError("a manifest needs a non-empty name")
    where = _infer_root(r, env, default) if subdir is None else ManifestRoot(env=env, default=default, subdir=subdir)
    files = []
    for rel in _list_files(r, pattern, None if exclude is None else Path(exclude)):
        fp = r / rel
        files.append(ManifestFile(rel, fp.stat().st_size, sha256_file(fp)))
    if not files:
        raise InputError(f"no files match {pattern!r}", r)
    return Manifest(name=name, files=tuple(files), root=where, description=description,
                    license=license, source=source, pattern=pattern)


def write_manifest(
    path: PathLike,
    root: PathLike,
    name: str,
    *,
    description: str = "",
    license: str = "",
    source: str = "",
    pattern: str = "**/*",
    env: Optional[str] = "SCAN2CAD_SHARED",
    default: str = "../shared",
    subdir: Optional[str] = None,
) -> Manifest:
    """Build the manifest of ``root`` (see :func:`build_manifest`) and write it to ``path`` atomically.

    The manifest file itself is never listed, even when written inside ``root``.
    """
    m = build_manifest(root, name, description=description, license=license, source=source, pattern=pattern,
                       env=env, default=default, subdir=subdir, exclude=path)
    write_json_atomic(path, m.to_json())
    log.info("wrote manifest %s: %d files, %d bytes", path, len(m.files), m.total_bytes)
    return m


def verify_manifest(manifest_path: PathLike, root: Optional[PathLike] = None) -> VerifyReport:
    """Check the files a manifest lists against the folder (:func:`resolve_root` with ``root``).

    Sizes are compared first; the SHA-256 is computed only when the size matches.
    Raises InputError for a bad manifest or when the root folder does not exist.
    """
    mp = Path(manifest_path)
    m = load_manifest(mp)
    r = resolve_root(m, root)
    if not r.is_dir():
        hint = f"set {m.root.env} or pass --root" if m.root.env else "pass --root"
        raise InputError(f"data folder of manifest {m.name!r} not found ({hint})", r)
    ok, missing, changed = 0, [], []
    for f in m.files:
        fp = r / f.path
        if not fp.is_file():
            missing.append(f.path)
            continue
        size = fp.stat().st_size
        if size != f.size:
            changed.append(FileProblem(f.path, f"size {size} != {f.size}"))
            continue
        digest = sha256_file(fp)
        if digest != f.sha256:
            changed.append(FileProblem(f.path, f"sha256 {digest[:12]}... != {f.sha256[:12]}..."))
            continue
        ok += 1
    listed = {f.path for f in m.files}
    unexpected = [p for p in _list_files(r, m.pattern, mp) if p not in listed]
    report = VerifyReport(m.name, r, ok, tuple(missing), tuple(changed), tuple(unexpected))
    log.debug("verified %s: %s", mp, report.lines()[0])
    return report
