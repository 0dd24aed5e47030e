"""Input discovery: scan files, scan folders, photo sets, objects folders, folders of those."""
from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest
from scan2cad_jrd.testing.pipeline import make_registry, make_scans, write_pipeline

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.pipeline.items import discover, discover_items
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch

QUIET = RunOptions(progress=False)


def _touch(p, data=b"x"):
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


def test_single_scan_file(tmp_path):
    f = _touch(tmp_path / "room scan.ply")
    (item,) = discover_items([f])
    assert (item.name, item.kind, item.paths, item.root) == ("room_scan", "scan", (f,), f)


def test_explicit_txt_is_a_scan_but_not_found_in_folders(tmp_path):
    f = _touch(tmp_path / "a.txt")
    _touch(tmp_path / "b.pcd")
    assert discover_items([f])[0].kind == "scan"
    assert [i.name for i in discover_items([tmp_path])] == ["b"]


def test_photo_folder_is_one_item(tmp_path):
    d = tmp_path / "statue"
    imgs = [_touch(d / f"{i:03d}.JPG") for i in range(3)]
    _touch(d / "K.txt")
    _touch(d / ".hidden.jpg")
    (item,) = discover_items([d])
    assert item.kind == "photos" and item.name == "statue" and item.root == d
    assert list(item.paths) == imgs


def test_objects_folder_by_manifest_or_name(tmp_path):
    a = tmp_path / "kitchen"
    _touch(a / "chair.ply")
    _touch(a / "table.npz")
    (a / "objects.json").write_text(json.dumps({"objects": []}))
    b = tmp_path / "office_objects"
    _touch(b / "desk.pcd")
    items = {i.name: i for i in discover_items([a, b])}
    assert items["kitchen"].kind == "objects" and items["office_objects"].kind == "objects"
    assert [p.name for p in items["kitchen"].paths] == ["chair.ply", "table.npz", "objects.json"]


def test_folder_of_everything_with_unique_names(tmp_path):
    root = tmp_path / "batch"
    _touch(root / "a.ply")
    _touch(root / "sub1" / "a.ply")
    _touch(root / "sub2" / "a.ply")
    _touch(root / "sub2" / "notes.md")
    _touch(root / "photos1" / "x.png")
    _touch(root / "sub1" / "chairs_objects" / "c0.xyz")
    _touch(root / ".cache" / "z.ply")
    items = discover_items([root])
    kinds = {i.name: i.kind for i in items}
    assert kinds == {"batch__a": "scan", "sub1__a": "scan", "sub2__a": "scan", "photos1": "photos",
                     "chairs_objects": "objects"}
    assert len({i.name for i in items}) == len(items)


def test_same_stem_in_two_inputs_is_numbered_when_paths_do_not_differ(tmp_path):
    a = _touch(tmp_path / "x" / "scan.ply")
    b = _touch(tmp_path / "y" / "scan.pcd")
    names = sorted(i.name for i in discover_items([a, b]))
    assert names == ["scan", "scan-2"]


def test_duplicate_inputs_are_used_once(tmp_path):
    a = _touch(tmp_path / "s.ply")
    assert len(discover_items([a, a])) == 1


def test_output_folder_inside_input_is_skipped(tmp_path):
    _touch(tmp_path / "a.ply")
    _touch(tmp_path / "out" / "item" / "01_read" / "points.ply")
    assert [i.name for i in discover_items([tmp_path], exclude=[tmp_path / "out"])] == ["a"]


@pytest.mark.parametrize("make, needle", [
    (lambda d: d / "missing.ply", "does not exist"),
    (lambda d: (d / "empty").mkdir() or d / "empty", "found no scans"),
    (lambda d: _touch(d / "empty_objects" / "readme.md").parent, "objects folder holds no point files"),
])
def test_bad_inputs_raise_input_error_naming_the_path(tmp_path, make, needle):
    path = make(tmp_path)
    with pytest.raises(InputError) as e:
        discover_items([path])
    assert needle in str(e.value) and e.value.path == str(path)


def test_earlier_output_folder_inside_an_input_is_never_read_as_input(tmp_path, monkeypatch):
    monkeypatch.delenv("S2C_TEST_RUNLOG", raising=False)
    scans = tmp_path / "scans"
    make_scans(scans, 2)
    pipe = write_pipeline(tmp_path / "p.toml", ["copy", "stats"])
    # a first run writes its output inside the input folder (stage folders full of .npz clouds)
    assert run_batch([scans], scans / "run1", pipeline=pipe, registry=make_registry(), options=QUIET).ok
    # a stage folder that looks like an objects folder, as the segment stage writes it
    seg = scans / "run1" / "scan_00" / "04_segment"
    seg.mkdir()
    (seg / "objects.json").write_text(json.dumps({"objects": []}))
    found = discover([scans])
    assert sorted(i.name for i in found.items) == ["scan_00", "scan_01"]
    assert any(s.path == scans / "run1" and "output folder of scan2cad" in s.reason for s in found.skipped)
    # an output written before the marker existed is recognised by the pipeline's own files
    (scans / "run1" / ".scan2cad-output").unlink()
    for item in ("scan_00", "scan_01"):
        (scans / "run1" / item / ".scan2cad-output").unlink()
    assert sorted(i.name for i in discover_items([scans])) == ["scan_00", "scan_01"]
    # a later run with another output folder sees only the two scans
    res = run_batch([scans], tmp_path / "run2", pipeline=pipe, registry=make_registry(), options=QUIET)
    assert res.ok and [s.item for s in res.statuses] == ["scan_00", "scan_01"]


def test_skipped_paths_are_logged_and_listed_in_the_summary(tmp_path, caplog, monkeypatch):
    monkeypatch.delenv("S2C_TEST_RUNLOG", raising=False)
    root = tmp_path / "in"
    make_scans(root, 1)
    (root / "folder.ply").mkdir()  # a directory named like a scan file
    _touch(root / "folder.ply" / "readme.md")
    _touch(root / "notes.docx")
    _touch(root / "chair.glb")
    os.symlink("loop", root / "loop")  # a link to itself
    sub = root / "sub"
    sub.mkdir()
    os.symlink("..", sub / "up")  # a link back to an ancestor
    _touch(root / "empty_objects" / "readme.md")
    pipe = write_pipeline(tmp_path / "p.toml", ["copy"])
    with caplog.at_level(logging.INFO, logger="scan2cad_jrd.pipeline.items"):
        res = run_batch([root], tmp_path / "out", pipeline=pipe, registry=make_registry(), options=QUIET)
    assert res.ok and [s.item for s in res.statuses] == ["scan_00"]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    reasons = {os.path.relpath(s["path"], root): s["reason"] for s in summary["skipped"]}
    assert "unknown extension '.docx'" in reasons["notes.docx"]
    assert "unknown extension '.glb'" in reasons["chair.glb"]
    assert "named like a scan file" in reasons["folder.ply"]
    assert "unknown extension '.md'" in reasons[os.path.join("folder.ply", "readme.md")]
    assert "link loop" in reasons["loop"]
    assert "was already searched (a symbolic link loop" in reasons[os.path.join("sub", "up")]
    assert "no point files" in reasons["empty_objects"]
    logged = caplog.text
    for path in reasons:
        assert f"skipped {root / path}: " in logged


def test_explicit_input_of_unknown_type_fails_as_an_item_not_the_batch(tmp_path):
    scan = tmp_path / "scan.npy"
    np.save(scan, np.random.default_rng(0).normal(size=(50, 3)))
    doc = _touch(tmp_path / "model.docx")
    pipe = write_pipeline(tmp_path / "p.toml", ["read"])
    res = run_batch([scan, doc], tmp_path / "out", pipeline=pipe, registry=make_registry(), options=QUIET)
    by = {s.item: s for s in res.statuses}
    assert by["scan"].ok and not by["model"].ok
    assert by["model"].error["stage"] == "read" and by["model"].error["type"] == "InputError"
    assert str(doc) in by["model"].error["message"] and "extension '.docx'" in by["model"].error["message"]


def test_no_input_at_all():
    with pytest.raises(InputError, match="no input"):
        discover_items([])


def test_shared_photo_sets_and_scans(shared_data):
    items = discover_items([shared_data / "photos", shared_data / "scans" / "pcl"])
    kinds = {i.name: i.kind for i in items}
    assert kinds["sceaux_castle"] == "photos" and kinds["statue"] == "photos"
    assert sum(k == "scan" for k in kinds.values()) == 4
    castle = next(i for i in items if i.name == "sceaux_castle")
    assert len(castle.paths) == 11 and all(p.suffix == ".JPG" for p in castle.paths)
    assert np.all([p.is_file() for i in items for p in i.paths])
