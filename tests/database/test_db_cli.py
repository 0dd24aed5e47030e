"""`scan2cad db build | info | preview`."""
from __future__ import annotations

import json

from PIL import Image

from scan2cad_jrd.cli.main import main
from scan2cad_jrd.database.store import SourceDatabase
from scan2cad_jrd.io.meshes import write_scene_glb
from scan2cad_jrd.testing.shapes import box_chair_parts


def test_build_info_preview_procedural(tmp_path, capsys):
    db = tmp_path / "db.h5"
    assert main(["db", "build", "procedural", "-o", str(db), "--n-per-category", "1", "--max-parts", "12"]) == 0
    out = capsys.readouterr().out
    assert "3 sources (0 skipped)" in out and (tmp_path / "db.report.json").is_file()
    opened = SourceDatabase.open(db)
    assert len(opened) == 3 and max(e["n_parts"] for e in opened.index) <= 12
    assert main(["db", "info", str(db)]) == 0
    out = capsys.readouterr().out
    assert "3 sources" in out and "categories: cabinet 1, chair 1, table 1" in out and "symmetric:" in out
    assert main(["db", "info", str(db), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_sources"] == 3 and sum(summary["part_count_histogram"].values()) == 3
    png = tmp_path / "sheet.png"
    assert main(["db", "preview", str(db), "-o", str(png), "--n", "2"]) == 0
    with Image.open(png) as im:
        assert im.size[0] > 100 and im.size[1] > 100


def test_build_scenes_with_options_and_errors(tmp_path, capsys):
    root = tmp_path / "models"
    root.mkdir()
    write_scene_glb(root / "thing.glb", box_chair_parts(), up_axis="y")
    (root / "junk.obj").write_text("v 0 0 0\n")
    db = tmp_path / "s.h5"
    rc = main(["db", "build", str(root), "-o", str(db), "--up", "y", "--category", "chair", "--max-parts", "4"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "1 sources (1 skipped)" in out and "skipped junk" in out
    s = SourceDatabase.open(db).get("thing")
    assert s.category == "chair" and s.n_parts == 4
    assert s.box_centers[:, 2].argmax() == s.part_names.index("back")  # Y-up file read back upright
    assert main(["db", "build", str(tmp_path / "nope"), "-o", str(db)]) == 2
    assert main(["db", "build", str(root), "-o", str(db), "--up", "x"]) == 2
    (tmp_path / "bad.h5").write_bytes(b"nope")
    assert main(["db", "info", str(tmp_path / "bad.h5")]) == 2
    assert str(tmp_path / "bad.h5") in capsys.readouterr().err
