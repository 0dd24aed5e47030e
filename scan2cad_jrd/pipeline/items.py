"""Input discovery: what the user pointed the toolkit at → a list of items.

An INPUT is one of

* a scan file (points or a mesh used as a scan: ``.ply .pcd .xyz .pts .npy .npz .las .laz .obj
  .stl .off``; ``.txt``/``.csv`` too when named explicitly) → one ``scan`` item;
* a photo-set folder: a folder with image files directly inside (``.jpg .jpeg .png .tif .tiff .bmp
  .webp``) → one ``photos`` item (the folder);
* a pre-segmented objects folder: a folder holding an ``objects.json`` file, or whose name ends in
  ``objects`` (``kitchen_objects/``), with one point file per object → one ``objects`` item;
* a folder of those (scan files, photo-set folders, objects folders, nested folders of them).

Hidden files and folders (``.name``) are ignored, and so is any folder the pipeline wrote (it holds
an output marker, see :mod:`scan2cad_jrd.pipeline.outputs`). Every other path inside a folder that
is not used (unknown extension, a folder named ``x.ply`` holding no scans, a broken link or link
loop, an objects folder without point files, ...) is logged and listed with its reason
(:func:`discover`; the runner writes the list to ``summary.json``). A file named explicitly is an
item whatever its extension: if it cannot be read, that item fails, not the batch. Item names are unique, made of
``[A-Za-z0-9._-]``: the file stem or folder name, with parent folder names prefixed on collisions.
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

from scan2cad_jrd.errors import InputError, PathLike
from scan2cad_jrd.pipeline.outputs import output_marker_in

logger = logging.getLogger(__name__)

POINT_EXTENSIONS = frozenset({".ply", ".pcd", ".xyz", ".pts", ".npy", ".npz", ".las", ".laz"})
MESH_SCAN_EXTENSIONS = frozenset({".obj", ".stl", ".off"})
SCAN_EXTENSIONS = POINT_EXTENSIONS | MESH_SCAN_EXTENSIONS
EXPLICIT_ONLY_EXTENSIONS = frozenset({".txt", ".csv"})
IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"})
OBJECTS_MANIFEST = "objects.json"
_MAX_DEPTH = 6


@dataclass(frozen=True)
class Item:
    """One unit of work.

    name : unique in the batch, safe as a folder name.
    kind : ``"scan"`` | ``"photos"`` | ``"objects"``.
    paths : the input files: the scan file; the image files of a photo set; the per-object point
        files of an objects folder (and its ``objects.json`` when present), sorted.
    root : the scan file itself, or the folder of a photo set / objects folder.
    """

    name: str
    kind: str
    paths: Tuple[Path, ...]
    root: Path

    def to_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "root": str(self.root), "paths": [str(p) for p in self.paths]}


@dataclass(frozen=True)
class Skipped:
    """A path discovery did not use, and why (logged, and listed in ``summary.json``)."""

    path: Path
    reason: str

    def to_json(self) -> dict:
        return {"path": str(self.path), "reason": self.reason}


@dataclass(frozen=True)
class Discovery:
    """What :func:`discover` found: the items (input order) and every path it skipped, with the reason."""

    items: List[Item]
    skipped: List[Skipped]


Found = List[Tuple[Tuple[str, ...], str, Tuple[Path, ...], Path]]


def _visible(p: Path) -> bool:
    return not p.name.startswith(".")


def _known() -> str:
    return ", ".join(sorted(SCAN_EXTENSIONS))


class _Walk:
    """One discovery pass: what was found, what was skipped, which folders were entered."""

    def __init__(self, exclude: Sequence[Path]) -> None:
        self.exclude = list(exclude)
        self.found: Found = []
        self.skipped: List[Skipped] = []
        self.entered: set = set()

    def skip(self, path: Path, reason: str, level: int = logging.INFO) -> None:
        logger.log(level, "skipped %s: %s", path, reason)
        self.skipped.append(Skipped(path, reason))

    def listing(self, folder: Path) -> Optional[List[Path]]:
        try:
            return sorted(folder.iterdir())
        except OSError as e:
            self.skip(folder, f"cannot list the folder ({e.strerror or e})", logging.WARNING)
            return None

    def folder(self, folder: Path, rel: Tuple[str, ...], depth: int) -> None:
        if any(_same(folder, e) for e in self.exclude):
            self.skip(folder, "the output folder of this run")
            return
        marker = output_marker_in(folder)
        if marker:
            self.skip(folder, f"an output folder of scan2cad (holds {marker}); not an input")
            return
        real = folder.resolve()
        if real in self.entered:
            self.skip(folder, f"{real} was already searched (a symbolic link loop, or a second way to "
                              "the same folder)", logging.WARNING)
            return
        self.entered.add(real)
        children = self.listing(folder)
        if children is None:
            return
        images = [p for p in children if _visible(p) and p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
        if images:
            self.found.append((rel, "photos", tuple(images), folder))
            return
        if (folder / OBJECTS_MANIFEST).is_file() or folder.name.lower().endswith("objects"):
            self.objects_folder(folder, rel, children)
            return
        if depth >= _MAX_DEPTH:
            self.skip(folder, f"deeper than {_MAX_DEPTH} folders below the input: not searched", logging.WARNING)
            return
        before = len(self.found)
        visible = [c for c in children if _visible(c)]
        for child in visible:
            self.entry(child, rel, depth)
        if len(self.found) == before and folder.suffix.lower() in SCAN_EXTENSIONS:
            self.skip(folder, f"a folder named like a scan file ({folder.suffix}) holding no scans", logging.WARNING)
        elif not visible and depth > 0:
            self.skip(folder, "empty folder")

    def entry(self, child: Path, rel: Tuple[str, ...], depth: int) -> None:
        if child.is_symlink() and not child.exists():
            self.skip(child, "broken symbolic link or symbolic link loop", logging.WARNING)
        elif child.is_dir():
            self.folder(child, rel + (child.name,), depth + 1)
        elif not child.is_file():
            self.skip(child, "not a regular file or folder", logging.WARNING)
        elif child.suffix.lower() in SCAN_EXTENSIONS:
            self.found.append((rel + (child.stem,), "scan", (child,), child))
        elif child.suffix.lower() in EXPLICIT_ONLY_EXTENSIONS:
            self.skip(child, f"{child.suffix.lower()} files are read only when named explicitly as inputs")
        else:
            self.skip(child, f"unknown extension {child.suffix.lower() or '(none)'!r} (scan files: {_known()})")

    def objects_folder(self, folder: Path, rel: Tuple[str, ...], children: List[Path]) -> None:
        files = []
        for p in children:
            if not _visible(p) or p.name == OBJECTS_MANIFEST:
                continue
            if p.is_file() and p.suffix.lower() in SCAN_EXTENSIONS:
                files.append(p)
            else:
                self.skip(p, f"not a point file of the objects folder (point files: {_known()})")
        if not files:
            self.skip(folder, "objects folder holds no point files", logging.WARNING)
            return
        manifest = folder / OBJECTS_MANIFEST
        self.found.append((rel, "objects", tuple(files + ([manifest] if manifest.is_file() else [])), folder))


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _safe(part: str) -> str:
    s = _UNSAFE.sub("_", part).strip("._")
    return s or "item"


def _unique_names(rels: List[Tuple[str, ...]]) -> List[str]:
    """The shortest unique suffix of each relative path, joined with '__'; numbered if still equal."""
    n = len(rels)
    depth = [1] * n
    while True:
        names = ["__".join(_safe(p) for p in r[-d:]) if r else "item" for r, d in zip(rels, depth)]
        groups: Dict[str, List[int]] = {}
        for i, nm in enumerate(names):
            groups.setdefault(nm, []).append(i)
        grow = [i for g in groups.values() if len(g) > 1 for i in g if depth[i] < len(rels[i])]
        if not grow:
            break
        for i in grow:
            depth[i] += 1
    seen: Dict[str, int] = {}
    result = []
    for nm in names:
        k = seen.get(nm, 0)
        seen[nm] = k + 1
        result.append(nm if k == 0 else f"{nm}-{k + 1}")
    return result


def discover(inputs: Iterable[PathLike], exclude: Sequence[PathLike] = ()) -> Discovery:
    """Turn INPUT paths into items (see the module docstring for the rules) and list what was skipped.

    ``exclude``: folders never entered (e.g. the output folder when it lies inside an input);
    folders holding a toolkit output marker (:mod:`scan2cad_jrd.pipeline.outputs`) are never
    entered either. Inside folders, every file or folder that is not used is logged and listed
    with the reason (unknown extension, link loop, ...). A file named explicitly is always an
    item, whatever its extension: when it cannot be read, that item fails at its read stage and
    the batch goes on.
    Raises InputError naming the path when an input does not exist, or when nothing at all was
    found (then naming the first input that gave nothing, with the reason).
    """
    walk = _Walk([Path(e) for e in exclude])
    given = [Path(os.fspath(p)) for p in inputs]
    if not given:
        raise InputError("no input given")
    empty: List[Tuple[Path, str]] = []
    for path in given:
        if not path.exists():
            raise InputError("input does not exist", path)
        if path.is_dir():
            before, n_skipped = len(walk.found), len(walk.skipped)
            walk.folder(path, (path.resolve().name,), 0)
            if len(walk.found) == before:
                why = "found no scans, photo sets or objects folders in this folder"
                own = [s.reason for s in walk.skipped[n_skipped:] if s.path == path]
                empty.append((path, own[0] if own else why))
                if not own:
                    walk.skip(path, why, logging.WARNING)
        else:
            if path.suffix.lower() not in SCAN_EXTENSIONS | EXPLICIT_ONLY_EXTENSIONS:
                logger.warning("%s: not a known scan file extension (%s); its item will fail if it cannot be read",
                               path, _known())
            walk.found.append(((path.stem,), "scan", (path,), path))
    if not walk.found:
        path, why = empty[0]
        raise InputError(why, path)
    roots: Dict[Path, int] = {}
    unique = []
    for entry in walk.found:
        key = entry[3].resolve()
        if key in roots:
            logger.warning("input %s given twice; using it once", entry[3])
            continue
        roots[key] = len(unique)
        unique.append(entry)
    names = _unique_names([e[0] for e in unique])
    items = [Item(name=nm, kind=kind, paths=paths, root=root) for nm, (_, kind, paths, root) in zip(names, unique)]
    logger.info("found %d items: %s%s", len(items),
                ", ".join(f"{k}={sum(i.kind == k for i in items)}" for k in ("scan", "photos", "objects")),
                f"; skipped {len(walk.skipped)} path(s)" if walk.skipped else "")
    return Discovery(items=items, skipped=walk.skipped)


def discover_items(inputs: Iterable[PathLike], exclude: Sequence[PathLike] = ()) -> List[Item]:
    """The items of :func:`discover` (what was skipped is logged)."""
    return discover(inputs, exclude).items
