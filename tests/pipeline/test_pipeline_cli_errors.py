"""No traceback reaches the user: every failure of `scan2cad` is one line naming the path and what
was being done, with a non-zero exit code; the traceback goes to OUT/run.log (terminal: only -v)."""
from __future__ import annotations

import json
import os
import pathlib
import time

import pytest
from scan2cad_jrd.testing.pipeline import make_registry, make_scans, write_pipeline

from scan2cad_jrd.cli.main import main
from scan2cad_jrd.pipeline import runner


@pytest.fixture()
def test_stages(monkeypatch, tmp_path):
    monkeypatch.setattr(runner, "default_registry", make_registry)
    monkeypatch.delenv("S2C_TEST_RUNLOG", raising=False)


def _args(tmp_path, out):
    make_scans(tmp_path / "scans", 1)
    pipe = write_pipeline(tmp_path / "p.toml", ["copy"])
    return ["run", str(tmp_path / "scans"), "-o", str(out), "-p", str(pipe), "-q"]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1, err
    return errors[0]


def test_output_path_is_an_existing_file(tmp_path, capsys, test_stages):
    out = tmp_path / "out.txt"
    out.write_text("not a folder")
    assert main(_args(tmp_path, out)) == 2
    line = _one_line_error(capsys)
    assert str(out) in line and "output folder" in line


def _deny(monkeypatch, target, what):
    """Make creating ``target`` (a folder via Path.mkdir, or a file via os.open) fail with EACCES, as
    on a read-only folder (the tests may run as root, which ignores permission bits)."""
    if what == "mkdir":
        real = pathlib.Path.mkdir

        def mkdir(self, *a, **k):
            if pathlib.Path(self) == target:
                raise PermissionError(13, "Permission denied", str(self))
            return real(self, *a, **k)

        monkeypatch.setattr(pathlib.Path, "mkdir", mkdir)
    else:
        real_open = os.open

        def deny_open(path, flags, *a, **k):
            if pathlib.Path(path).parent == target and flags & os.O_CREAT:
                raise PermissionError(13, "Permission denied", str(path))
            return real_open(path, flags, *a, **k)

        monkeypatch.setattr(os, "open", deny_open)


@pytest.mark.parametrize("what", ["mkdir", "open"])
def test_read_only_output_folder(tmp_path, capsys, test_stages, monkeypatch, what):
    out = tmp_path / "ro" / "out"
    if what == "open":
        out.mkdir(parents=True)
    args = _args(tmp_path, out)
    _deny(monkeypatch, out if what == "mkdir" else out, what)
    assert main(args) == 2
    line = _one_line_error(capsys)
    assert str(out) in line and "Permission denied" in line


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores folder permissions")
def test_really_read_only_output_folder(tmp_path, capsys, test_stages):
    ro = tmp_path / "ro"
    ro.mkdir()
    args = _args(tmp_path, ro / "out")
    ro.chmod(0o555)
    try:
        assert main(args) == 2
    finally:
        ro.chmod(0o755)
    assert str(ro / "out") in _one_line_error(capsys)


def test_unreachable_scheduler_fails_fast_with_one_line(tmp_path, capsys, test_stages):
    pytest.importorskip("distributed", reason="dask[distributed] is an optional dependency")
    args = _args(tmp_path, tmp_path / "out") + ["--executor", "dask", "--scheduler", "tcp://127.0.0.1:9",
                                                "--scheduler-timeout", "2"]
    t0 = time.monotonic()
    assert main(args) == 2
    assert time.monotonic() - t0 < 20
    line = _one_line_error(capsys)
    assert "tcp://127.0.0.1:9" in line and "scheduler" in line


def test_manifest_with_an_absolute_pattern(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    (data / "a.txt").write_text("a")
    manifest = tmp_path / "m.json"
    assert main(["data", "manifest", str(data), "-o", str(manifest), "--name", "m"]) == 0
    doc = json.loads(manifest.read_text())
    doc["pattern"] = str(data / "**" / "*")
    manifest.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["data", "verify", str(manifest), "--root", str(data)]) == 2
    line = _one_line_error(capsys)
    assert str(manifest) in line and "pattern" in line


def test_unexpected_error_is_one_line_and_its_traceback_goes_to_run_log(tmp_path, capsys, test_stages, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(runner, "summary_json", boom)
    out = tmp_path / "out"
    args = _args(tmp_path, out)
    rc = main(args)
    assert rc not in (0, 1)
    line = _one_line_error(capsys)
    assert "RuntimeError" in line and "simulated bug" in line and str(out / "run.log") in line
    log = (out / "run.log").read_text()
    assert "Traceback" in log and "simulated bug" in log
    # -v: the traceback is shown on the terminal too
    assert main(["-v"] + args) == rc
    assert "Traceback" in capsys.readouterr().err


def test_unexpected_os_error_names_the_path_and_the_operation(tmp_path, capsys, test_stages, monkeypatch):
    def full(out, statuses):
        raise OSError(28, "No space left on device", str(out / "index.html"))

    monkeypatch.setattr(runner, "write_index", full)  # the name the runner calls
    out = tmp_path / "out"
    assert main(_args(tmp_path, out)) == 2
    line = _one_line_error(capsys)
    assert "No space left on device" in line and str(out / "index.html") in line and "full" in line


@pytest.mark.parametrize("flag, needle", [("--model", "scan2cad train"), ("--db", "scan2cad db build")])
def test_bad_model_or_database_is_found_before_any_item_runs(tmp_path, capsys, test_stages, flag, needle):
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\x00garbage" * 100)
    out = tmp_path / "out"
    assert main(_args(tmp_path, out) + [flag, str(bad)]) == 2
    line = _one_line_error(capsys)
    assert str(bad) in line and flag in line and needle in line
    assert not (out / "scan_00").exists()  # no item ran
