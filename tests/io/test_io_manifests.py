"""Manifests: write/load round trip, verification catching changed, missing and unexpected files,
root resolution precedence, bad manifests."""
from __future__ import annotations

import hashlib
import json
import shutil

import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.io.checksums import sha256_file
from scan2cad_jrd.io.manifests import (
    REPO_ROOT,
    SCHEMA,
    Manifest,
    ManifestRoot,
    load_manifest,
    resolve_root,
    verify_manifest,
    write_manifest,
)


@pytest.fixture()
def data_dir(tmp_path):
    d = tmp_path / "data"
    (d / "sub").mkdir(parents=True)
    (d / "a.bin").write_bytes(bytes(range(256)) * 40)
    (d / "b.txt").write_text("hello\n")
    (d / "sub" / "c.json").write_text('{"k": 1}\n')
    (d / ".hidden").write_text("skip me")
    return d


def test_sha256_matches_hashlib_of_whole_file(tmp_path):
    p = tmp_path / "big.bin"
    data = bytes(range(256)) * 20000  # > 1 MiB chunk
    p.write_bytes(data)
    assert sha256_file(p) == hashlib.sha256(data).hexdigest()


def test_write_then_verify_ok(tmp_path, data_dir):
    m = write_manifest(tmp_path / "m.json", data_dir, "demo", description="d", license="MIT", source="here")
    assert [f.path for f in m.files] == ["a.bin", "b.txt", "sub/c.json"]  # sorted, hidden skipped
    assert m.files[0].size == 10240
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["schema"] == SCHEMA and doc["name"] == "demo" and doc["license"] == "MIT"
    assert set(doc["root"]) == {"env", "default", "subdir"}
    assert load_manifest(tmp_path / "m.json") == m
    r = verify_manifest(tmp_path / "m.json")
    assert r.passed and r.ok == 3 and not r.missing and not r.changed and not r.unexpected
    assert "OK: 3/3" in r.lines()[0]


def test_verify_catches_changed_missing_unexpected(tmp_path, data_dir):
    write_manifest(tmp_path / "m.json", data_dir, "demo")
    copy = tmp_path / "copy"
    shutil.copytree(data_dir, copy)
    (copy / "b.txt").write_text("HELLO\n")  # same size, different bytes
    (copy / "sub" / "c.json").write_text('{"k": 12}\n')  # different size
    (copy / "a.bin").unlink()
    (copy / "new.dat").write_text("x")
    r = verify_manifest(tmp_path / "m.json", root=copy)
    assert not r.passed
    assert r.root == copy and r.ok == 0
    assert r.missing == ("a.bin",)
    assert [(c.path, c.reason.split()[0]) for c in r.changed] == [("b.txt", "sha256"), ("sub/c.json", "size")]
    assert r.unexpected == ("new.dat",)
    text = "\n".join(r.lines())
    assert "FAILED" in text and "missing     a.bin" in text and "unexpected  new.dat" in text
    # the original folder still verifies
    assert verify_manifest(tmp_path / "m.json").passed


def test_unexpected_alone_does_not_fail(tmp_path, data_dir):
    write_manifest(tmp_path / "m.json", data_dir, "demo")
    (data_dir / "extra.txt").write_text("x")
    r = verify_manifest(tmp_path / "m.json")
    assert r.passed and r.unexpected == ("extra.txt",)


def test_manifest_inside_its_root_does_not_list_itself(data_dir):
    m = write_manifest(data_dir / "MANIFEST.json", data_dir, "self")
    assert "MANIFEST.json" not in [f.path for f in m.files]
    assert verify_manifest(data_dir / "MANIFEST.json").unexpected == ()


def test_pattern_limits_files(tmp_path, data_dir):
    m = write_manifest(tmp_path / "m.json", data_dir, "txt", pattern="*.txt")
    assert [f.path for f in m.files] == ["b.txt"]
    assert verify_manifest(tmp_path / "m.json").unexpected == ()


def test_resolve_root_precedence(tmp_path, monkeypatch):
    base_env = tmp_path / "env_base"
    (base_env / "data" / "x").mkdir(parents=True)
    m = Manifest(name="n", files=(), root=ManifestRoot(env="S2C_TEST_ROOT", default="../shared", subdir="data/x"))
    monkeypatch.delenv("S2C_TEST_ROOT", raising=False)
    assert resolve_root(m) == (REPO_ROOT / "../shared").resolve() / "data/x"  # default, repo-relative
    monkeypatch.setenv("S2C_TEST_ROOT", str(base_env))
    assert resolve_root(m) == base_env / "data/x"  # env var beats default
    flag = tmp_path / "flag"
    flag.mkdir()
    assert resolve_root(m, flag) == flag  # flag beats env: the data folder itself
    assert resolve_root(m, base_env) == base_env / "data/x"  # ... or a base holding subdir
    absolute = Manifest(name="n", files=(), root=ManifestRoot(env=None, default=str(tmp_path), subdir=""))
    assert resolve_root(absolute) == tmp_path


def test_root_inferred_under_shared_base(tmp_path, monkeypatch):
    base = tmp_path / "shared"
    (base / "data" / "cad").mkdir(parents=True)
    (base / "data" / "cad" / "f.glb").write_bytes(b"glTF")
    monkeypatch.setenv("SCAN2CAD_SHARED", str(base))
    m = write_manifest(tmp_path / "m.json", base / "data" / "cad", "cad")
    assert m.root == ManifestRoot(env="SCAN2CAD_SHARED", default="../shared", subdir="data/cad")
    assert verify_manifest(tmp_path / "m.json").root == base / "data/cad"


@pytest.mark.parametrize(
    "doc, words",
    [
        ({"schema": "other/2", "name": "x", "files": []}, "unknown manifest schema"),
        ({"schema": SCHEMA, "files": []}, "'name'"),
        ({"schema": SCHEMA, "name": "x", "files": [{"path": "../etc/passwd", "size": 1, "sha256": "0" * 64}]}, "relative"),
        ({"schema": SCHEMA, "name": "x", "files": [{"path": "a", "size": 1, "sha256": "zz"}]}, "bad size or sha256"),
        ({"schema": SCHEMA, "name": "x", "files": [{"path": "a"}]}, "needs 'path'"),
        ({"schema": SCHEMA, "name": "x", "files": "a"}, "must be a list"),
    ],
)
def test_bad_manifests(tmp_path, doc, words):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=words) as info:
        load_manifest(p)
    assert info.value.path == str(p)


@pytest.mark.parametrize("path", ["../etc/passwd", "/etc/passwd", "a\\b"])
def test_bad_file_path_message_says_only_what_is_wrong(tmp_path, path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"schema": SCHEMA, "name": "x", "files": [{"path": path, "size": 1, "sha256": "0" * 64}]}))
    with pytest.raises(InputError) as info:
        load_manifest(p)
    assert info.value.reason == f"files[0]: file path {path!r} must be relative, POSIX, without '..'"


@pytest.mark.parametrize("pattern", ["/data/**/*", "../**/*", "C:/data/*"])
def test_non_relative_pattern_is_an_input_error(tmp_path, data_dir, pattern):
    write_manifest(tmp_path / "m.json", data_dir, "demo")
    doc = json.loads((tmp_path / "m.json").read_text())
    doc["pattern"] = pattern
    (tmp_path / "m.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="must be a glob relative to the data folder") as info:
        verify_manifest(tmp_path / "m.json")
    assert info.value.path == str(tmp_path / "m.json")
    with pytest.raises(InputError, match="must be a glob relative"):
        write_manifest(tmp_path / "n.json", data_dir, "n", pattern=pattern)


def test_bad_json_and_missing_root(tmp_path, data_dir):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        verify_manifest(tmp_path / "x.json")
    write_manifest(tmp_path / "m.json", data_dir, "demo")
    with pytest.raises(InputError, match="not found"):
        verify_manifest(tmp_path / "m.json", root=tmp_path / "nowhere")
    with pytest.raises(InputError, match="does not exist"):
        write_manifest(tmp_path / "n.json", tmp_path / "nowhere", "n")


@pytest.mark.shared
def test_shared_manifests_verify(shared_data):
    manifests = sorted((REPO_ROOT / "data_manifests").glob("*.json"))
    assert {p.stem for p in manifests} >= {
        "shared_cad_ikea", "shared_cad_polyhaven", "shared_scans_pcl", "shared_photos_sceaux_castle", "shared_photos_statue"
    }
    for p in manifests:
        r = verify_manifest(p)
        assert r.passed and r.ok == len(load_manifest(p).files) and not r.unexpected, r.lines()
