"""The Python examples in pipelines/ import nothing but the package (and the standard
library) and run from any folder."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "pipelines"
SCRIPTS = sorted(EXAMPLES.glob("*.py"))


def _run(script: str, *args: str, cwd: Path, timeout: int) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def test_examples_exist_and_import_only_the_package():
    assert {p.name for p in SCRIPTS} >= {"find_objects.py", "scans_to_cad.py"}
    for path in SCRIPTS:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                assert top == "scan2cad_jrd" or top in sys.stdlib_module_names, f"{path.name} imports {name}"


def test_find_objects_on_the_generated_room(tmp_path):
    res = _run("find_objects.py", cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    lines = res.stdout.splitlines()
    head = re.match(r"synthetic room seed 0: (\d+) points, support 'floor', (\d+) object\(s\)", lines[0])
    assert head, res.stdout
    n = int(head.group(2))
    assert n == 3  # the generated room holds 3 furniture pieces, all found
    assert [ln.split(":")[0] for ln in lines[1:1 + n]] == [f"object {i}" for i in range(n)]


@pytest.mark.slow
def test_scans_to_cad_runs_the_whole_pipeline(tmp_path):
    res = _run("scans_to_cad.py", str(tmp_path / "out"), cwd=tmp_path, timeout=900)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    found = re.search(r"^room_0: (\d+) object\(s\): (.+)$", res.stdout, re.M)
    assert found and int(found.group(1)) >= 1, res.stdout
    assert "1 ok, 0 failed" in res.stdout
    assert (tmp_path / "out" / "results" / "index.html").is_file()
    assert (tmp_path / "out" / "inputs" / "room_0.ply").is_file()
