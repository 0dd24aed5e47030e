"""Input discovery: what the user pointed the toolkit at → a list of items.

An INPUT is one of

* a scan file (points or a mesh used as a scan: ``.ply .pcd .xyz .pts .npy .npz .las .laz .obj
  .stl .off``; ``.txt``/``.csv`` too when named explicitly) → one ``scan`` item;
* a photo-set folder: a folder with image files directly inside (``.jpg .jpeg .png .tif .tiff .bmp
  .webp``) → one ``photos`` item (the folder);
* a pre-segmented objects folder: a folder holding an ``objects.json`` file, or whose name ends in
  ``objects`` (``kitchen_objects/``), with one point file per object → one ``objects`` item;
* a folder of those (scan files, photo-set folders, objects folders, nested folders of them).

Hidden files and folders (``.name``) are ignored. Item names are unique, made of
``[A-Za-z0-9._-]``: the file stem or folder name, with parent folder names prefixed on collisions.
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Sequence, Tuple

from scan2cad_jrd.errors import InputError, PathLike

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


def _visible(p: Path) -> bool:
    return not p.name.startswith(".")


def _images_in(folder: Path) -> List[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and _visible(p) and p.suffix.lower() in IMAGE_EXTENSIONS)


def _is_objects_folder(folder: Path) -> bool:
    return (folder / OBJECTS_MANIFEST).is_file() or folder.name.lower().endswith("objects")


def _objects_item_paths(folder: Path) -> List[Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and _visible(p) and p.suffix.lower() in SCAN_EXTENSIONS)
    manifest = folder / OBJECTS_MANIFEST
    return files + ([manifest] if manifest.is_file() else [])


def _classify_folder(folder: Path, rel: Tuple[str, ...], depth: int, exclude: Sequence[Path],
                     out: List[Tuple[Tuple[str, ...], str, Tuple[Path, ...], Path]]) -> None:
    if any(_same(folder, e) for e in exclude):
        return
    images = _images_in(folder)
    if images:
        out.append((rel, "photos", tuple(images), folder))
        return
    if _is_objects_folder(folder):
        paths = _objects_item_paths(folder)
        if not any(p.name != OBJECTS_MANIFEST for p in paths):
            raise InputError("objects folder holds no point files", folder)
        out.append((rel, "objects", tuple(paths), folder))
        return
    if depth >= _MAX_DEPTH:
        logger.warning("not looking below %s (deeper than %d folders)", folder, _MAX_DEPTH)
        return
    for child in sorted(folder.iterdir()):
        if not _visible(child):
            continue
        if child.is_dir():
            _classify_folder(child, rel + (child.name,), depth + 1, exclude, out)
        elif child.is_file() and child.suffix.lower() in SCAN_EXTENSIONS:
            out.append((rel + (child.stem,), "scan", (child,), child))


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


def discover_items(inputs: Iterable[PathLike], exclude: Sequence[PathLike] = ()) -> List[Item]:
    """Turn INPUT paths into items (see the module docstring for the rules).

    ``exclude``: folders never entered (e.g. the output folder when it lies inside an input).
    Raises InputError naming the path when an input does not exist, is of an unknown type, or when
    nothing at all was found.
    """
    found: List[Tuple[Tuple[str, ...], str, Tuple[Path, ...], Path]] = []
    excl = [Path(e) for e in exclude]
    given = [Path(os.fspath(p)) for p in inputs]
    if not given:
        raise InputError("no input given")
    for path in given:
        if not path.exists():
            raise InputError("input does not exist", path)
        if path.is_file():
            if path.suffix.lower() not in SCAN_EXTENSIONS | EXPLICIT_ONLY_EXTENSIONS:
                raise InputError(
                    f"not a scan file (known extensions: {', '.join(sorted(SCAN_EXTENSIONS | EXPLICIT_ONLY_EXTENSIONS))})",
                    path)
            found.append(((path.stem,), "scan", (path,), path))
        elif path.is_dir():
            before = len(found)
            _classify_folder(path, (path.resolve().name,), 0, excl, found)
            if len(found) == before:
                raise InputError("found no scans, photo sets or objects folders in this folder", path)
        else:
            raise InputError("not a file or folder", path)
    roots: Dict[Path, int] = {}
    unique = []
    for entry in found:
        key = entry[3].resolve()
        if key in roots:
            logger.warning("input %s given twice; using it once", entry[3])
            continue
        roots[key] = len(unique)
        unique.append(entry)
    names = _unique_names([e[0] for e in unique])
    items = [Item(name=nm, kind=kind, paths=paths, root=root) for nm, (_, kind, paths, root) in zip(names, unique)]
    logger.info("found %d items: %s", len(items),
                ", ".join(f"{k}={sum(i.kind == k for i in items)}" for k in ("scan", "photos", "objects")))
    return items
