"""Bad photo folders raise the right errors (InputError names the file; StageError carries the report)."""
import json

import numpy as np
import pytest
from PIL import Image

from scan2cad_jrd.errors import InputError, StageError
from scan2cad_jrd.photos import ReconstructConfig, reconstruct

SPARSE = ReconstructConfig(densify=False, max_image_size=320, max_features=1024)


def _noise(path, w=320, h=240, seed=0):
    Image.fromarray((np.random.default_rng(seed).random((h, w, 3)) * 255).astype(np.uint8)).save(path, quality=92)
    return path


def test_missing_folder_and_file(tmp_path):
    with pytest.raises(InputError) as e:
        reconstruct(tmp_path / "nope", tmp_path / "out", SPARSE)
    assert e.value.path == str(tmp_path / "nope") and "not found" in str(e.value)
    f = _noise(tmp_path / "a.jpg")
    with pytest.raises(InputError, match="not a folder"):
        reconstruct(f, tmp_path / "out", SPARSE)


def test_no_images(tmp_path):
    (tmp_path / "K.txt").write_text("1 0 0 0 1 0 0 0 1")
    with pytest.raises(InputError, match="no images found") as e:
        reconstruct(tmp_path, tmp_path / "out", SPARSE)
    assert e.value.path == str(tmp_path)


def test_one_image(tmp_path):
    _noise(tmp_path / "a.jpg")
    with pytest.raises(InputError, match="at least 2 readable photos to reconstruct, found 1"):
        reconstruct(tmp_path, tmp_path / "out", SPARSE)


def test_zero_byte_and_unreadable(tmp_path):
    for i in range(3):
        _noise(tmp_path / f"{i}.jpg", seed=i)
    (tmp_path / "3.jpg").write_bytes(b"")
    with pytest.raises(InputError) as e:
        reconstruct(tmp_path, tmp_path / "out", SPARSE)
    assert e.value.path == str(tmp_path / "3.jpg") and "0 bytes" in str(e.value)
    (tmp_path / "3.jpg").write_text("not a jpeg")
    with pytest.raises(InputError, match="3.jpg: cannot decode"):
        reconstruct(tmp_path, tmp_path / "out", SPARSE)


def test_nothing_registers_noise_images(tmp_path):
    """Three random-noise photos (one more zero-byte one, skipped): StageError with the report."""
    img = tmp_path / "img"
    img.mkdir()
    for i in range(3):
        _noise(img / f"{i}.png", seed=i)
    (img / "3.jpg").write_bytes(b"")
    out = tmp_path / "out"
    with pytest.raises(StageError) as e:
        reconstruct(img, out, ReconstructConfig(densify=False, max_image_size=320, skip_unreadable=True))
    err = e.value
    assert err.stage == "reconstruct" and "registered" in err.reason
    assert err.item == "img" and str(out) not in str(err)  # the photo set, not the output folder
    r = err.report
    assert r["n_found"] == 4 and r["n_used"] == 3 and r["n_registered"] == 0
    assert sorted(r["images_failed"]) == ["0.png", "1.png", "2.png"] and list(r["images_skipped"]) == ["3.jpg"]
    assert r["timings"]["extract"] > 0 and "match" in r["timings"]
    # The report is on disk too, and no temporary files are left behind.
    assert json.loads((out / "report.json").read_text())["n_registered"] == 0
    assert (out / "database.db").is_file()
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_sizes_too_different(tmp_path):
    _noise(tmp_path / "big.jpg", 1280, 960)
    _noise(tmp_path / "small.jpg", 160, 120)
    with pytest.raises(InputError) as e:
        reconstruct(tmp_path, tmp_path / "out", SPARSE)
    msg = str(e.value)
    assert "big.jpg is 1280x960" in msg and "small.jpg is 160x120" in msg and "8.0x" in msg


def test_known_intrinsics_need_one_size(tmp_path):
    _noise(tmp_path / "a.jpg", 320, 240)
    _noise(tmp_path / "b.jpg", 400, 300)
    (tmp_path / "K.txt").write_text("300 0 160\n0 300 120\n0 0 1\n")
    with pytest.raises(InputError, match="known intrinsics need photos of one size"):
        reconstruct(tmp_path, tmp_path / "out", SPARSE)


def test_bad_intrinsics_file(tmp_path):
    _noise(tmp_path / "a.jpg")
    _noise(tmp_path / "b.jpg", seed=1)
    (tmp_path / "K.txt").write_text("300 0 160\n0 300 120\n")
    with pytest.raises(InputError, match="K.txt: expected 9 numbers"):
        reconstruct(tmp_path, tmp_path / "out", SPARSE)


@pytest.mark.parametrize("kwargs, what", [
    ({"matcher": "vocab"}, "matcher"),
    ({"camera_model": "FISHEYE"}, "camera_model"),
    ({"intrinsics": ((1, 0, 0), (0, 1, 0))}, r"\(3, 3\)"),
    ({"num_threads": 0}, "num_threads"),
    ({"min_track_length": 1}, "min_track_length"),
    ({"max_image_size": 10}, "max_image_size"),
])
def test_config_validation(kwargs, what):
    with pytest.raises(InputError, match=what):
        ReconstructConfig(**kwargs)


def test_matcher_auto():
    c = ReconstructConfig()
    assert c.resolved_matcher(30) == "exhaustive" and c.resolved_matcher(31) == "sequential"
    assert ReconstructConfig(matcher="sequential").resolved_matcher(5) == "sequential"


def test_colmap_failure_becomes_stage_error(tmp_path, monkeypatch):
    import pycolmap

    for i in range(2):
        _noise(tmp_path / f"{i}.jpg", seed=i)

    def boom(*args, **kwargs):
        raise RuntimeError("Check failed: something inside COLMAP")

    monkeypatch.setattr(pycolmap, "match_exhaustive", boom)
    out = tmp_path / "out"
    with pytest.raises(StageError, match="COLMAP failed: Check failed") as e:
        reconstruct(tmp_path, out, SPARSE)
    assert "extract" in e.value.report["timings"]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
