"""ruff (the rule set in pyproject.toml's [tool.ruff]) passes over the package, tests, benchmarks and
pipeline examples. ruff is in the dev extra, which `make test` installs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ["scan2cad_jrd", "tests", "benchmarks", "pipelines"]


def test_ruff_passes():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", *CHECKED], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


def test_ruff_sees_the_config_and_the_code(tmp_path):
    """The check above can fail: the configured rules flag an unused import in a checked folder."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n")
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--config", str(ROOT / "pyproject.toml"),
                          str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and "F401" in res.stdout, res.stdout + res.stderr
