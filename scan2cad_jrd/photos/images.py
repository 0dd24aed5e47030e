"""A photo folder: list the images, check that each one decodes, read sizes and EXIF orientation.

COLMAP reads the stored pixels and ignores the EXIF orientation tag, so sizes here are the stored
(raw) sizes, and :func:`up_in_camera` gives the direction that is "up" for the photographer in the
raw camera frame (x right, y down, z forward) — what the gravity estimate needs.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
from PIL import Image, UnidentifiedImageError

from scan2cad_jrd.errors import InputError, PathLike

log = logging.getLogger(__name__)

#: Extensions (lower case) treated as photos; COLMAP reads all of them.
IMAGE_EXTENSIONS: Tuple[str, ...] = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
#: Photo formats COLMAP cannot read: reported as unreadable (with a hint) rather than ignored.
UNSUPPORTED_EXTENSIONS: Tuple[str, ...] = (".webp", ".heic", ".heif", ".avif")

_EXIF_ORIENTATION_TAG = 0x0112

# "Up" for the viewer, in the raw camera frame (x right, y down), per EXIF orientation value.
# Orientation 6 ("rotate 90° clockwise to display") has the stored left column as the visual top.
_UP_FOR_ORIENTATION: Dict[int, Tuple[float, float, float]] = {
    1: (0.0, -1.0, 0.0),
    2: (0.0, -1.0, 0.0),
    3: (0.0, 1.0, 0.0),
    4: (0.0, 1.0, 0.0),
    5: (-1.0, 0.0, 0.0),
    6: (-1.0, 0.0, 0.0),
    7: (1.0, 0.0, 0.0),
    8: (1.0, 0.0, 0.0),
}


@dataclass(frozen=True)
class PhotoInfo:
    """One readable photo: ``name`` relative to the folder, stored ``width`` x ``height`` pixels,
    EXIF ``orientation`` (1 when absent) and whether the EXIF data gives a focal length."""

    name: str
    width: int
    height: int
    orientation: int = 1
    has_exif_focal: bool = False


@dataclass
class PhotoFolder:
    """The result of scanning a folder.

    photos : the readable photos, sorted by name.
    skipped : name -> reason for each image file that could not be decoded (empty, truncated, ...).
    """

    root: Path
    photos: List[PhotoInfo]
    skipped: Dict[str, str] = field(default_factory=dict)

    @property
    def names(self) -> List[str]:
        return [p.name for p in self.photos]

    @property
    def sizes(self) -> List[Tuple[int, int]]:
        return [(p.width, p.height) for p in self.photos]


def up_in_camera(orientation: int) -> np.ndarray:
    """(3,) float64: the viewer's up direction in the raw camera frame for an EXIF orientation."""
    return np.array(_UP_FOR_ORIENTATION.get(int(orientation), (0.0, -1.0, 0.0)))


def list_image_files(image_dir: PathLike, extensions: Tuple[str, ...] = IMAGE_EXTENSIONS) -> List[Path]:
    """The image files directly inside ``image_dir`` (by extension, case-insensitive; hidden files
    such as ``._IMG_0001.JPG`` left out), sorted by name.

    Raises InputError when ``image_dir`` is not a folder.
    """
    root = Path(image_dir)
    if not root.exists():
        raise InputError("photo folder not found", root)
    if not root.is_dir():
        raise InputError("not a folder (expected a folder of photos)", root)
    return sorted(
        p for p in root.iterdir() if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in extensions
    )


def inspect_photo(path: PathLike) -> PhotoInfo:
    """Decode ``path`` (at reduced resolution where the format allows) and read its size and EXIF.

    Raises InputError naming the file when it is empty or does not decode.
    """
    p = Path(path)
    if p.stat().st_size == 0:
        raise InputError("image file is empty (0 bytes)", p)
    try:
        with Image.open(p) as im:
            width, height = im.size
            exif = im.getexif()
            orientation = int(exif.get(_EXIF_ORIENTATION_TAG, 1) or 1)
            # 0x8769 is the Exif sub-IFD; 0x920A FocalLength, 0xA405 FocalLengthIn35mmFilm.
            sub = exif.get_ifd(0x8769)
            has_focal = bool(sub.get(0x920A) or sub.get(0xA405))
            # JPEG draft mode decodes at 1/8 size: a full decode check at a fraction of the cost.
            im.draft("RGB", (max(1, width // 8), max(1, height // 8)))
            im.load()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise InputError(f"cannot decode the image ({e})", p) from e
    if width < 16 or height < 16:
        raise InputError(f"image is too small ({width}x{height} pixels)", p)
    return PhotoInfo(p.name, int(width), int(height), orientation, has_focal)


def scan_photo_folder(image_dir: PathLike, skip_unreadable: bool = False) -> PhotoFolder:
    """List and check the photos of ``image_dir``.

    An unreadable image raises InputError naming it, unless ``skip_unreadable``, in which case it is
    logged and listed in :attr:`PhotoFolder.skipped`. Raises InputError for a missing folder.
    """
    root = Path(image_dir)
    photos: List[PhotoInfo] = []
    skipped: Dict[str, str] = {}
    for path in list_image_files(root, IMAGE_EXTENSIONS + UNSUPPORTED_EXTENSIONS):
        try:
            if path.suffix.lower() in UNSUPPORTED_EXTENSIONS:
                raise InputError(f"COLMAP cannot read {path.suffix} photos: convert them to JPEG or PNG", path)
            photos.append(inspect_photo(path))
        except InputError as e:
            if not skip_unreadable:
                raise
            log.warning("skipping %s: %s", path, e.reason)
            skipped[path.name] = e.reason
    return PhotoFolder(root, photos, skipped)


def size_spread(photos: List[PhotoInfo]) -> float:
    """Ratio of the largest to the smallest long image side (1.0 when all agree)."""
    sides = [max(p.width, p.height) for p in photos]
    return float(max(sides) / min(sides)) if sides else 1.0


__all__ = [
    "IMAGE_EXTENSIONS",
    "UNSUPPORTED_EXTENSIONS",
    "PhotoInfo",
    "PhotoFolder",
    "up_in_camera",
    "list_image_files",
    "inspect_photo",
    "scan_photo_folder",
    "size_spread",
]
