"""benchmarks/provenance.py: the one header (machine, preset, command, date) of every results file."""
from __future__ import annotations

import importlib.util
import platform
import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def _provenance():
    """The module loaded from its file (benchmarks/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("bench_provenance", BENCH / "provenance.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_header_lines_in_order(monkeypatch):
    pv = _provenance()
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    lines = pv.header("Some benchmark", script=str(BENCH / "bench_x.py"), preset="tiny", argv=["--n", "a b"],
                      libraries=("numpy",), notes=["load average: 1.0 at start"])
    assert lines[:2] == ["# Some benchmark", ""]
    keys = [ln.split(":")[0] for ln in lines[2:-1]]
    assert keys == ["- machine", "- preset", "- command", "- date", "- load average"]
    assert lines[-1] == ""
    machine = lines[2]
    assert f"Python {platform.python_version()}" in machine and "OMP_NUM_THREADS=3" in machine
    assert re.search(r"numpy \d+\.\d+", machine)
    assert lines[3] == "- preset: tiny"
    assert re.fullmatch(r"- date: \d{4}-\d{2}-\d{2} \(UTC\)", lines[5])


def test_command_reruns_from_the_repository_root(monkeypatch):
    pv = _provenance()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cmd = pv.command(str(BENCH / "bench_x.py"), ["--out", "a b", "--quick"])
    assert cmd == "python benchmarks/bench_x.py --out 'a b' --quick"
    assert shlex.split(cmd)[1:] == ["benchmarks/bench_x.py", "--out", "a b", "--quick"]
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert pv.command(str(BENCH / "bench_x.py"), []) == "OMP_NUM_THREADS=1 python benchmarks/bench_x.py"


def test_every_benchmark_uses_the_shared_header():
    scripts = sorted(BENCH.glob("bench_*.py"))
    assert len(scripts) >= 9
    for s in scripts:
        text = s.read_text()
        assert "from provenance import" in text, s.name
        assert "platform." not in text and "def _machine" not in text, s.name
