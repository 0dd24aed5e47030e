"""The run log of the test stages: every actual run of a test stage (and every load of the JSON test
database) appends ``<stage> <item> <pid> <OMP_NUM_THREADS> <torch threads>`` to ``$S2C_TEST_RUNLOG``
when that variable is set, so tests can tell which stages were redone, in which process, with how
many threads."""
from __future__ import annotations

import os
from pathlib import Path
from typing import List, Tuple

import torch


def log_run(stage: str, item: str) -> None:
    """Append ``<stage> <item> <pid> <OMP_NUM_THREADS> <torch threads>`` to $S2C_TEST_RUNLOG."""
    path = os.environ.get("S2C_TEST_RUNLOG")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{stage} {item} {os.getpid()} {os.environ.get('OMP_NUM_THREADS')} {torch.get_num_threads()}\n")


def read_runlog(path: Path) -> List[Tuple[str, ...]]:
    """``(stage, item)`` of every logged run, in order ([] when the log does not exist)."""
    if not Path(path).exists():
        return []
    return [tuple(line.split()[:2]) for line in Path(path).read_text().splitlines() if line.strip()]
