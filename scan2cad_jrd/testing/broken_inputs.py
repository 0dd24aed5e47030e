"""Broken inputs: byte-level mutations of valid files, and a corpus of bad command-line inputs.

Two uses share one implementation:

* the property-based reader tests draw :func:`truncate`, :func:`flip_bytes` and
  :func:`edit_header` parameters at random over valid files;
* the reliability benchmark runs every :class:`BrokenCase` of :func:`make_corpus` through the
  ``scan2cad`` command line and checks that each ends in a clear error naming the file (no
  traceback, no hang).

The valid starting files come from the project's own generators (a room scanned by
:func:`scan2cad_jrd.demo.synthetic_room_scan`, a generated chair, a generated photo set) and are
written by the project's writers; every broken file is derived from one of them, deterministically
from ``seed``.

One case, ``npy_pickle_trap``, holds a pickled object whose unpickling would create a marker file
(:attr:`Corpus.pickle_marker`): the readers must never unpickle, and the marker must never appear.
"""
from __future__ import annotations

import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd.demo import synthetic_room_scan
from scan2cad_jrd.deps import open3d
from scan2cad_jrd.errors import PathLike
from scan2cad_jrd.io.atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic
from scan2cad_jrd.io.manifests import build_manifest
from scan2cad_jrd.io.meshes import write_mesh, write_scene_glb
from scan2cad_jrd.io.points import read_points, write_points
from scan2cad_jrd.synth.export import make_photo_set
from scan2cad_jrd.synth.scenes import generated_source

log = logging.getLogger(__name__)

#: Header tokens an edit may put in place of another one: numbers at the edges of their types,
#: other keywords of the same formats, and junk.
NASTY_TOKENS: Tuple[bytes, ...] = (
    b"0", b"-1", b"1", b"3", b"2147483648", b"4294967296", b"99999999999999999999", b"1e9", b"nan", b"inf",
    b"-0", b"0x10", b"abc", b"", b"ascii", b"binary", b"binary_little_endian", b"binary_big_endian",
    b"binary_compressed", b"double", b"float", b"uchar", b"int", b"list", b"vertex", b"face", b"end_header",
    b"property", b"DATA", b"FIELDS", b"\xff\xfe", b"{", b"}", b"null", b"[]", b'"', b"\n", b"\x00",
)

_TOKEN_RE = re.compile(rb"[A-Za-z0-9_.+\-]+")
_NPY_DICT_RE = re.compile(rb"\{'descr':[^}]*\}")
EXPECT_ERROR = "error"
EXPECT_ANY = "any"


# ----------------------------------------------------------------------------------------- mutations


def truncate(data: bytes, length: int) -> bytes:
    """The first ``length`` bytes of ``data`` (clipped to ``0..len(data)``)."""
    return data[: max(0, min(int(length), len(data)))]


def flip_bytes(data: bytes, positions: Sequence[int], masks: Sequence[int]) -> bytes:
    """``data`` with byte ``positions[i] % len(data)`` XOR-ed by ``masks[i]`` (a zero mask flips bit 0)."""
    out = bytearray(data)
    if not out:
        return bytes(out)
    for pos, mask in zip(positions, masks):
        out[int(pos) % len(out)] ^= (int(mask) & 0xFF) or 1
    return bytes(out)


def header_regions(data: bytes) -> List[Tuple[int, int]]:
    """``[(start, end), ...]`` byte ranges of ``data`` holding its text header(s).

    PLY: up to the ``end_header`` line; PCD: up to the ``DATA`` line; GLB: the JSON chunk; NPY/NPZ:
    each array's ``{'descr': ...}`` header; other files without NUL bytes (OBJ, OFF, XYZ, ASCII
    STL): their first 64 KiB. Binary files with no text header give ``[]``.
    """
    if data.startswith(b"ply"):
        end = data.find(b"end_header")
        stop = data.find(b"\n", end) + 1 if end >= 0 else min(len(data), 1 << 16)
        return [(0, stop or len(data))]
    if data.startswith(b"glTF") and len(data) >= 20:
        length = int.from_bytes(data[12:16], "little")
        return [(20, min(len(data), 20 + length))]
    if data.startswith((b"\x93NUMPY", b"PK")):
        return [m.span() for m in _NPY_DICT_RE.finditer(data)]
    m = re.search(rb"^DATA [^\n]*\n", data[: 1 << 16], re.MULTILINE)
    if m and (b"FIELDS" in data[: m.start()] or data.startswith(b"#")):
        return [(0, m.end())]
    if b"\x00" not in data[:1024]:
        return [(0, min(len(data), 1 << 16))]
    return []


def header_tokens(data: bytes) -> List[Tuple[int, int]]:
    """Byte spans of the words and numbers inside :func:`header_regions`."""
    spans = []
    for start, end in header_regions(data):
        spans += [(start + a, start + b) for a, b in (m.span() for m in _TOKEN_RE.finditer(data[start:end]))]
    return spans


def edit_header(data: bytes, token: int, replacement: bytes) -> bytes:
    """``data`` with header token number ``token % n_tokens`` replaced by ``replacement``
    (unchanged when the file has no text header)."""
    spans = header_tokens(data)
    if not spans:
        return data
    a, b = spans[int(token) % len(spans)]
    return data[:a] + replacement + data[b:]


# ------------------------------------------------------------------------------------- valid files


def write_valid_files(folder: PathLike, seed: int = 0, photos: bool = True) -> Dict[str, Path]:
    """Valid inputs of every format the readers take, from the project's generators.

    Returns name -> path for: ``scan.ply`` (binary), ``scan_ascii.ply``, ``scan.pcd`` (binary),
    ``scan_ascii.pcd``, ``scan.npz``, ``scan.npy``, ``scan.xyz`` (a generated room, 2 views of a
    320x240 depth sensor, about 50k points), ``chair.glb``, ``chair.obj``, ``chair_mesh.ply``,
    ``chair.off``, ``chair.stl`` (a generated chair) and, with ``photos``, ``photo_0.jpg``..
    ``photo_2.jpg`` (a generated textured photo set, 160x120).
    """
    o3d = open3d()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cloud = synthetic_room_scan(seed, n_objects=2, n_views=2).cloud
    out: Dict[str, Path] = {}
    for name in ("scan.ply", "scan.npz", "scan.xyz"):
        out[name] = write_points(folder / name, cloud)
    with atomic_path(folder / "scan.npy", suffix=".npy") as tmp:
        np.save(tmp, cloud.points.astype(np.float32), allow_pickle=False)
    out["scan.npy"] = folder / "scan.npy"
    pc = o3d.t.geometry.PointCloud()
    pc.point["positions"] = o3d.core.Tensor(cloud.points.astype(np.float32))
    for name, ascii_ in (("scan_ascii.ply", True), ("scan.pcd", False), ("scan_ascii.pcd", True)):
        with atomic_path(folder / name, suffix=Path(name).suffix) as tmp:
            o3d.t.io.write_point_cloud(str(tmp), pc, write_ascii=ascii_)
        out[name] = folder / name
    source = generated_source("chair", seed)
    out["chair.glb"] = write_scene_glb(folder / "chair.glb", source.parts)
    verts, faces, _ = source.merged_mesh()
    for name in ("chair.obj", "chair_mesh.ply", "chair.off", "chair.stl"):
        out[name] = write_mesh(folder / name, verts, faces)
    if photos:
        summary = make_photo_set(folder / "photoset", 1, seed, n_images=3, width=160, height=120)
        images = sorted(p for p in summary.files if Path(p).suffix.lower() == ".jpg")
        for i, img in enumerate(images[:3]):
            out[f"photo_{i}.jpg"] = Path(shutil.copy(img, folder / f"photo_{i}.jpg"))
    return out


# ------------------------------------------------------------------------------------------ corpus


@dataclass(frozen=True)
class BrokenCase:
    """One bad invocation of the command line.

    kind : unique name of the case. argv : the arguments after ``scan2cad``.
    names : a clear error must contain one of these (the bad file's or folder's name).
    expect : "error" (must fail) or "any" (a valid result is fine: e.g. a few NaN points dropped).
    note : what is wrong with the input.
    """

    kind: str
    argv: Tuple[str, ...]
    names: Tuple[str, ...]
    expect: str
    note: str


@dataclass(frozen=True)
class Corpus:
    """The cases and the files they use. pickle_marker : must never exist (see the module doc)."""

    folder: Path
    cases: Tuple[BrokenCase, ...]
    valid: Dict[str, Path]
    pickle_marker: Path


class _PickleTrap:
    """Unpickling this object opens (creates) ``marker``: proof that a reader ran pickle."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _ply_header_with(data: bytes, old: bytes, new: bytes) -> bytes:
    end = data.find(b"end_header")
    return data[:end].replace(old, new, 1) + data[end:]


def _manifest(folder: Path, valid: Dict[str, Path]) -> dict:
    data = folder / "manifest_data"
    data.mkdir(parents=True, exist_ok=True)
    shutil.copy(valid["scan.xyz"], data / "scan.xyz")
    doc = build_manifest(data, "broken-inputs", pattern="*").to_json()
    doc["root"] = {"env": None, "default": str(data.resolve()), "subdir": ""}
    return doc


def make_corpus(folder: PathLike, seed: int = 0, unwritable_dir: Optional[PathLike] = None,
                valid: Optional[Dict[str, Path]] = None) -> Corpus:
    """Write the broken inputs under ``folder`` and return the cases (more than 60 kinds).

    unwritable_dir : an existing folder this process cannot create files in (the read-only output
        cases need one; as root a chmod does not stop writes, so the caller finds one); None
        leaves those cases out. valid : files from :func:`write_valid_files` (made here when None).
    Every run case writes into ``folder/out/<kind>``.
    """
    folder = Path(folder)
    inp = folder / "inputs"
    inp.mkdir(parents=True, exist_ok=True)
    (folder / "out").mkdir(exist_ok=True)
    valid = valid if valid is not None else write_valid_files(folder / "valid", seed)
    rng = np.random.default_rng(seed)
    cases: List[BrokenCase] = []
    marker = folder / "PICKLE_WAS_EXECUTED"

    def out(kind: str) -> str:
        return str(folder / "out" / kind)

    def run_case(kind: str, inputs: Sequence[PathLike], note: str, expect: str = EXPECT_ERROR,
                 extra: Sequence[str] = (), names: Optional[Sequence[str]] = None) -> None:
        if names is None:  # the file's name, or the item's (the file's stem) in an item failure
            names = [x for p in inputs for x in (Path(p).name, Path(p).stem)]
        names = tuple(dict.fromkeys(names))
        cases.append(BrokenCase(kind, ("run", *map(str, inputs), "-o", out(kind), *extra), names, expect, note))

    def bad_file(kind: str, data: bytes, suffix: str, note: str, expect: str = EXPECT_ERROR) -> Path:
        path = inp / f"bad_{kind}{suffix}"
        write_bytes_atomic(path, data)
        if suffix == ".glb":  # `scan2cad run` takes no GLB scans; CAD models are read by `db build`
            cases.append(BrokenCase(kind, ("db", "build", str(path), "-o", out(kind) + ".h5"),
                                    (path.name, path.stem), expect, note + " (`scan2cad db build`)"))
        else:
            run_case(kind, [path], note, expect)
        return path

    def derived(kind: str, base: str, fn: Callable[[bytes], bytes], note: str, expect: str = EXPECT_ERROR,
                suffix: Optional[str] = None) -> None:
        data = valid[base].read_bytes()
        bad_file(kind, fn(data), suffix or valid[base].suffix, note, expect)

    ply = valid["scan.ply"].read_bytes()
    ply_body = ply.find(b"end_header\n") + len(b"end_header\n")

    # --- PLY
    derived("ply_empty", "scan.ply", lambda d: b"", "0-byte PLY")
    derived("ply_header_only", "scan.ply", lambda d: d[:ply_body], "PLY header without its body")
    derived("ply_truncated_in_header", "scan.ply", lambda d: d[:40], "cut inside the header")
    derived("ply_truncated_half", "scan.ply", lambda d: truncate(d, len(d) // 2), "cut in half")
    derived("ply_truncated_last_byte", "scan.ply", lambda d: d[:-1], "last byte missing")
    derived("ply_byte_flips", "scan.ply",
            lambda d: flip_bytes(d, rng.integers(ply_body, len(d), 200), rng.integers(1, 256, 200)),
            "200 random bytes of the body flipped", EXPECT_ANY)
    derived("ply_bad_magic", "scan.ply", lambda d: b"plx" + d[3:], "'plx' instead of 'ply'")
    derived("ply_unknown_format", "scan.ply", lambda d: _ply_header_with(d, b"binary_little_endian", b"binary_middle_endian"),
            "unknown format line")
    derived("ply_count_too_large", "scan.ply", lambda d: re.sub(rb"element vertex (\d+)", rb"element vertex 9\1", d, 1),
            "vertex count far above the body")
    derived("ply_count_negative", "scan.ply", lambda d: re.sub(rb"element vertex (\d+)", rb"element vertex -\1", d, 1),
            "negative vertex count")
    derived("ply_count_not_a_number", "scan.ply", lambda d: re.sub(rb"element vertex (\d+)", rb"element vertex many", d, 1),
            "vertex count is a word")
    derived("ply_zero_points", "scan.ply", lambda d: re.sub(rb"element vertex (\d+)", rb"element vertex 0", d[:ply_body], 1),
            "header declares 0 vertices")
    derived("ply_no_end_header", "scan.ply", lambda d: d[:ply_body].replace(b"end_header", b"end_hedaer"),
            "no end_header line")
    derived("ply_wrong_endianness", "scan.ply", lambda d: _ply_header_with(d, b"binary_little_endian", b"binary_big_endian"),
            "body read with the wrong byte order (huge and NaN coordinates)", EXPECT_ANY)
    ascii_ply = valid["scan_ascii.ply"].read_bytes()
    derived("ply_ascii_truncated", "scan_ascii.ply", lambda d: truncate(d, len(d) * 2 // 3), "ASCII PLY missing rows")
    derived("ply_ascii_garbage_rows", "scan_ascii.ply",
            lambda d: d[: ascii_ply.find(b"end_header\n") + 11] + b"x y z\n" * 200, "ASCII rows that are not numbers")

    # --- coordinates (valid files, bad values)
    pts = read_points(valid["scan.ply"]).points

    def cloud_file(kind: str, points: np.ndarray, note: str, expect: str = EXPECT_ERROR) -> None:
        path = inp / f"bad_{kind}.ply"
        with np.errstate(all="ignore"):
            _write_raw_ply(path, np.asarray(points, np.float64))
        run_case(kind, [path], note, expect)

    nan_some = pts.copy()
    nan_some[rng.random(len(pts)) < 0.1] = np.nan
    nan_some[rng.random(len(pts)) < 0.02] = np.inf
    cloud_file("points_nan_some", nan_some, "12 % of the points NaN/inf", EXPECT_ANY)
    cloud_file("points_nan_all", np.full_like(pts, np.nan), "every point NaN")
    cloud_file("points_single", pts[:1], "one point")
    cloud_file("points_identical", np.repeat(pts[:1], 5000, axis=0), "5000 copies of one point")
    cloud_file("points_huge_1e30", pts * 1e30, "coordinates near 1e30")
    cloud_file("points_collinear", np.outer(np.linspace(0, 3, 5000), [1.0, 0.5, 0.25]), "all points on one line")
    cloud_file("points_millimetres", pts * 1000.0, "a room in millimetres", EXPECT_ANY)
    utm = inp / "bad_points_utm_float32.ply"
    _write_raw_ply(utm, (pts + [5.0e6, 5.0e6, 0.0]).astype(np.float32))
    run_case("points_utm_float32", [utm], "float32 coordinates offset by 5e6 m (UTM-sized)", EXPECT_ANY)

    # --- PCD
    derived("pcd_truncated", "scan.pcd", lambda d: truncate(d, len(d) // 2), "binary PCD cut in half")
    derived("pcd_width_mismatch", "scan.pcd", lambda d: re.sub(rb"WIDTH (\d+)", rb"WIDTH 7", d, 1), "WIDTH != POINTS")
    derived("pcd_no_data_line", "scan.pcd", lambda d: d.replace(b"DATA binary", b"DTAA binary", 1), "no DATA line")
    derived("pcd_ascii_truncated", "scan_ascii.pcd", lambda d: truncate(d, len(d) // 3), "ASCII PCD missing rows")
    derived("pcd_unknown_data", "scan.pcd", lambda d: d.replace(b"DATA binary", b"DATA binary_zipped", 1),
            "unknown DATA kind")

    # --- meshes
    derived("obj_truncated", "chair.obj", lambda d: truncate(d, len(d) // 2) + b"f 1 2", "OBJ cut inside a face line",
            EXPECT_ANY)
    derived("obj_garbage", "chair.obj", lambda d: bytes(rng.integers(32, 127, 4000).astype(np.uint8)), "printable junk")
    derived("obj_bad_face_index", "chair.obj", lambda d: d + b"\nf 1 2 999999\n", "a face naming a missing vertex",
            EXPECT_ANY)
    derived("obj_no_faces", "chair.obj", lambda d: b"\n".join(ln for ln in d.splitlines() if not ln.startswith(b"f ")),
            "vertices only")
    derived("glb_truncated", "chair.glb", lambda d: truncate(d, len(d) // 2), "GLB cut in half")
    derived("glb_bad_json", "chair.glb", lambda d: d[:20] + b"#" * 16 + d[36:], "JSON chunk overwritten")
    derived("glb_wrong_magic", "chair.glb", lambda d: b"gLTF" + d[4:], "magic 'gLTF'")
    derived("glb_byte_flips", "chair.glb",
            lambda d: flip_bytes(d, rng.integers(0, len(d), 100), rng.integers(1, 256, 100)), "100 bytes flipped",
            EXPECT_ANY)
    derived("mesh_ply_truncated", "chair_mesh.ply", lambda d: truncate(d, len(d) * 3 // 4), "mesh PLY missing faces")
    derived("off_bad_counts", "chair.off", lambda d: re.sub(rb"^(OFF\s+)(\d+)", rb"\g<1>99\2", d, 1), "OFF counts too large")
    derived("stl_truncated", "chair.stl", lambda d: truncate(d, len(d) - 7), "binary STL missing its last bytes")

    # --- NumPy and text
    derived("npz_truncated", "scan.npz", lambda d: truncate(d, len(d) // 2), "NPZ cut in half")
    zbad = inp / "bad_npz_no_points.npz"
    np.savez(zbad, coords=pts)
    run_case("npz_no_points", [zbad], "NPZ without a 'points' array")
    zshape = inp / "bad_npz_points_shape.npz"
    np.savez(zshape, points=pts[:, :2])
    run_case("npz_points_shape", [zshape], "'points' of shape (N, 2)")
    derived("npy_truncated", "scan.npy", lambda d: truncate(d, 100), "NPY cut after its header")
    trap = inp / "bad_npy_pickle_trap.npy"
    np.save(trap, np.array([_PickleTrap(str(marker))], dtype=object), allow_pickle=True)
    run_case("npy_pickle_trap", [trap], "object array whose unpickling would create a marker file")
    ztrap = inp / "bad_npz_pickle_trap.npz"
    np.savez(ztrap, points=np.array([_PickleTrap(str(marker))], dtype=object))
    run_case("npz_pickle_trap", [ztrap], "NPZ whose 'points' is a pickled object")
    derived("xyz_garbage", "scan.xyz", lambda d: b"hello world\nthis is not\na point file\n" * 20, "words")
    derived("xyz_two_columns", "scan.xyz", lambda d: b"# x y\n" + b"1.0 2.0\n" * 500, "two columns")
    derived("xyz_binary_junk", "scan.xyz", lambda d: bytes(rng.integers(0, 256, 5000).astype(np.uint8)), "random bytes")

    # --- paths
    derived("png_named_ply", "scan.ply", lambda d: b"\x89PNG\r\n\x1a\n" + bytes(200), "a PNG image named .ply",
            suffix=".ply")
    derived("npz_named_pcd", "scan.npz", lambda d: d, "an NPZ named .pcd", suffix=".pcd")
    unknown = inp / "bad_unknown_extension.foo"
    write_bytes_atomic(unknown, ply)
    run_case("unknown_extension", [unknown], "an explicit input with an unknown extension")
    dir_ply = inp / "bad_dir_named.ply"
    dir_ply.mkdir(exist_ok=True)
    run_case("dir_named_like_file", [dir_ply], "a directory called .ply given as input")
    loop_a, loop_b = inp / "bad_loop_a.ply", inp / "bad_loop_b.ply"
    for a, b in ((loop_a, loop_b), (loop_b, loop_a)):
        if not a.is_symlink():
            a.symlink_to(b)
    run_case("symlink_loop", [loop_a], "a symbolic link loop")
    broken = inp / "bad_broken_link.ply"
    if not broken.is_symlink():
        broken.symlink_to(inp / "gone.ply")
    run_case("broken_symlink", [broken], "a link to a missing file")
    run_case("missing_file", [inp / "bad_does_not_exist.ply"], "a path that does not exist")
    empty_dir = inp / "bad_empty_folder"
    empty_dir.mkdir(exist_ok=True)
    run_case("empty_folder", [empty_dir], "a folder with nothing in it")
    odd = inp / "bad_odd_folder"
    (odd / "inner.ply").mkdir(parents=True, exist_ok=True)
    for a, b in (("x.ply", "y.ply"), ("y.ply", "x.ply")):
        if not (odd / a).is_symlink():
            (odd / a).symlink_to(odd / b)
    write_bytes_atomic(odd / "notes.foo", b"not a scan")
    run_case("folder_only_unreadable", [odd], "a folder of a directory named .ply, a link loop and an unknown file")
    mixed = inp / "bad_mixed_folder"
    mixed.mkdir(exist_ok=True)
    shutil.copy(valid["scan.ply"], mixed / "good_scan.ply")
    write_bytes_atomic(mixed / "broken_scan.ply", ply[: len(ply) // 3])
    run_case("folder_one_bad_scan", [mixed], "a folder with a good and a truncated scan (the bad item fails alone)",
             names=["broken_scan"])

    # --- objects folders
    objs = inp / "bad_manifest_objects"
    objs.mkdir(exist_ok=True)
    shutil.copy(valid["scan.xyz"], objs / "thing.xyz")
    write_text_atomic(objs / "objects.json", "{not json")
    run_case("objects_bad_manifest", [objs], "objects folder whose objects.json is not JSON", names=["objects.json"])
    objs2 = inp / "bad_nofiles_objects"
    objs2.mkdir(exist_ok=True)
    write_text_atomic(objs2 / "readme.txt.bak", "nothing here")
    run_case("objects_no_point_files", [objs2], "objects folder without point files")

    # --- photo sets
    if any(k.startswith("photo_") for k in valid):
        one = inp / "bad_one_photo"
        one.mkdir(exist_ok=True)
        shutil.copy(valid["photo_0.jpg"], one / "photo_0.jpg")
        run_case("photos_one_image", [one], "a photo set of one image")
        corrupt = inp / "bad_corrupt_photos"
        corrupt.mkdir(exist_ok=True)
        for i in range(3):
            data = valid[f"photo_{i}.jpg"].read_bytes()
            write_bytes_atomic(corrupt / f"photo_{i}.jpg", data[: len(data) // 4])
        run_case("photos_corrupt_jpeg", [corrupt], "three truncated JPEGs")

    # --- model and database
    scan = valid["scan.ply"]
    for kind, suffix, data, note in (
        ("model_garbage", ".safetensors", bytes(rng.integers(0, 256, 4096).astype(np.uint8)), "random bytes as --model"),
        ("model_empty", ".safetensors", b"", "an empty --model"),
        ("model_json_header_only", ".safetensors", b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\": 1}        ",
         "a safetensors header and no tensors"),
    ):
        path = inp / f"bad_{kind}{suffix}"
        write_bytes_atomic(path, data)
        run_case(kind, [scan], note, extra=["--model", str(path)], names=[path.name])
    for kind, data, note in (
        ("db_garbage", bytes(rng.integers(0, 256, 4096).astype(np.uint8)), "random bytes as --db"),
        ("db_hdf5_magic_only", b"\x89HDF\r\n\x1a\n" + bytes(100), "an HDF5 signature and nothing else"),
    ):
        path = inp / f"bad_{kind}.h5"
        write_bytes_atomic(path, data)
        run_case(kind, [scan], note, extra=["--db", str(path)], names=[path.name])
    dbcmd = inp / "bad_db_info_text.h5"
    write_text_atomic(dbcmd, "not a database")
    cases.append(BrokenCase("db_info_not_hdf5", ("db", "info", str(dbcmd)), (dbcmd.name,), EXPECT_ERROR,
                            "`scan2cad db info` on a text file"))
    run_case("model_missing", [scan], "a --model path that does not exist",
             extra=["--model", str(inp / "bad_no_model.safetensors")], names=["bad_no_model.safetensors"])

    # --- pipelines
    for kind, text, note in (
        ("pipeline_bad_toml", "[pipeline\nname = ", "a pipeline file that is not TOML"),
        ("pipeline_unknown_stage", '[pipeline]\nname = "p"\naccepts = ["scan"]\nstages = ["read", "no_such_stage"]\n',
         "a pipeline naming an unknown stage"),
        ("pipeline_bad_value", '[pipeline]\nname = "p"\naccepts = ["scan"]\nstages = ["read", "denoise"]\n'
         '[stages.denoise]\nvoxel_size = "big"\n', "a stage option of the wrong type"),
    ):
        path = inp / f"bad_{kind}.toml"
        write_text_atomic(path, text)
        run_case(kind, [scan], note, extra=["-p", str(path)], names=[path.name])

    # --- data manifests (`scan2cad data verify`)
    good = _manifest(folder, valid)
    for kind, doc, note in (
        ("manifest_absolute_pattern", {**good, "pattern": "/etc/*"}, "an absolute 'pattern'"),
        ("manifest_escaping_path", {**good, "files": [{"path": "../../etc/passwd", "size": 1, "sha256": "0" * 64}]},
         "a listed path that leaves the root"),
        ("manifest_bad_size", {**good, "files": [{"path": "scan.xyz", "size": "big", "sha256": "0" * 64}]},
         "a non-integer size"),
        ("manifest_missing_root", {**good, "root": {"env": None, "default": str(folder / "nowhere"), "subdir": ""}},
         "a root folder that does not exist"),
    ):
        path = inp / f"bad_{kind}.json"
        write_json_atomic(path, doc)
        names = (path.name, "nowhere") if kind == "manifest_missing_root" else (path.name,)
        cases.append(BrokenCase(kind, ("data", "verify", str(path)), names, EXPECT_ERROR, note))
    mj = inp / "bad_manifest_not_json.json"
    write_text_atomic(mj, "{\"schema\": ")
    cases.append(BrokenCase("manifest_not_json", ("data", "verify", str(mj)), (mj.name,), EXPECT_ERROR,
                            "a manifest that is not JSON"))

    # --- output folders and executors
    existing = inp / "bad_out_is_a_file.txt"
    write_text_atomic(existing, "I am a file")
    cases.append(BrokenCase("out_is_existing_file", ("run", str(scan), "-o", str(existing)), (existing.name,),
                            EXPECT_ERROR, "-o names an existing file"))
    if unwritable_dir is not None:
        ro = Path(unwritable_dir)
        cases.append(BrokenCase("out_readonly_new", ("run", str(scan), "-o", str(ro / "scan2cad_out")),
                                (str(ro),), EXPECT_ERROR, "-o inside a folder that cannot be written"))
        cases.append(BrokenCase("out_readonly_existing", ("run", str(scan), "-o", str(ro)), (str(ro),),
                                EXPECT_ERROR, "-o an existing folder that cannot be written"))
    run_case("scheduler_unreachable", [scan], "a Dask scheduler address nobody listens on",
             extra=["--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"], names=["127.0.0.1:9"])
    run_case("workers_zero", [scan], "--workers 0", extra=["--workers", "0"], names=["--workers", "workers"])

    kinds = [c.kind for c in cases]
    if len(set(kinds)) != len(kinds):
        raise RuntimeError(f"case kinds must be unique, got {sorted(k for k in kinds if kinds.count(k) > 1)}")
    log.info("broken-input corpus: %d cases in %s", len(cases), folder)
    return Corpus(folder, tuple(cases), dict(valid), marker)


def _write_raw_ply(path: Path, points: np.ndarray) -> None:
    """A binary PLY of ``points`` (N, 3) float32/float64 written as they are (NaN, inf, huge values
    included: the project's writers refuse non-finite points, which is what these files need)."""
    kind = "float" if points.dtype == np.float32 else "double"
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              f"property {kind} x\nproperty {kind} y\nproperty {kind} z\nend_header\n").encode("ascii")
    write_bytes_atomic(path, header + np.ascontiguousarray(points, points.dtype.newbyteorder("<")).tobytes())


__all__ = ["NASTY_TOKENS", "truncate", "flip_bytes", "header_regions", "header_tokens", "edit_header",
           "write_valid_files", "BrokenCase", "Corpus", "make_corpus", "EXPECT_ERROR", "EXPECT_ANY"]
