"""The local process pool gives the same bytes as a serial run, caps each worker's threads, loads
resources once per worker and survives a worker process dying."""
from __future__ import annotations

import json
import os

import pytest

from scan2cad_jrd.pipeline.executors import LocalExecutor, threads_per_worker
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.testing.json_database import write_test_database
from scan2cad_jrd.testing.pipeline import make_registry, make_scans, stage_outputs, write_pipeline
from scan2cad_jrd.testing.runlog import read_runlog
from scan2cad_jrd.testing.shapes import box_source


def test_local_pool_matches_serial_and_survives_a_dying_worker(tmp_path, monkeypatch):
    make_scans(tmp_path / "scans", 5)
    pipe = write_pipeline(tmp_path / "p.toml", ["copy", "stats", "fake_retrieve"])
    monkeypatch.setenv("S2C_TEST_RUNLOG", str(tmp_path / "runlog.txt"))
    db = write_test_database(tmp_path / "db.json", [box_source()])
    opts = RunOptions(progress=False, resources={"database": db}, write_index=False)
    serial = run_batch([tmp_path / "scans"], tmp_path / "serial", pipeline=pipe, registry=make_registry(), options=opts)
    assert serial.ok

    monkeypatch.setenv("S2C_TEST_EXIT_ITEM", "scan_01")
    ex = LocalExecutor(workers=2)
    pooled = run_batch([tmp_path / "scans"], tmp_path / "pool", pipeline=pipe, registry=make_registry(),
                       executor=ex, options=opts)
    by = {s.item: s for s in pooled.statuses}
    assert [s.item for s in pooled.statuses] == [s.item for s in serial.statuses]
    assert not by["scan_01"].ok and by["scan_01"].error["type"] == "WorkerCrashed"
    assert all(by[n].ok for n in by if n != "scan_01")
    status = json.loads((tmp_path / "pool" / "scan_01" / "status.json").read_text())
    assert status["error"]["stage"] == "worker"
    lines = [line.split() for line in (tmp_path / "runlog.txt").read_text().splitlines()]
    pids = {x[2] for x in lines}
    assert str(os.getpid()) in pids and len(pids) >= 2  # the serial run here, the pool elsewhere
    pool_lines = [x for x in lines if x[2] != str(os.getpid())]
    loads = [x for x in pool_lines if x[0] == "load_database"]
    # a sibling killed with the broken pool may redo its stage in flight
    assert {x[1] for x in pool_lines if x[0] == "fake_retrieve"} == {"scan_00", "scan_02", "scan_03", "scan_04"}
    want = str(threads_per_worker(2))
    assert all(x[3] == want and x[4] == want for x in pool_lines)  # workers' thread pools are capped
    assert len(loads) == len({x[2] for x in loads})  # at most once per worker process
    assert len(loads) < sum(x[0] == "fake_retrieve" for x in pool_lines)

    cfg = json.loads((tmp_path / "pool" / "pipeline.resolved.json").read_text())
    assert cfg["executor"] == {"executor": "LocalExecutor", "workers": 2, "start_method": "spawn",
                               "threads_per_worker": threads_per_worker(2)}

    monkeypatch.delenv("S2C_TEST_EXIT_ITEM")
    n = len(read_runlog(tmp_path / "runlog.txt"))
    again = run_batch([tmp_path / "scans"], tmp_path / "pool", pipeline=pipe, registry=make_registry(),
                      options=opts)  # resumed in this process: only the crashed item is left
    assert again.ok
    redone = [x for x in read_runlog(tmp_path / "runlog.txt")[n:] if x[0] != "load_database"]
    assert redone == [("copy", "scan_01"), ("stats", "scan_01"), ("fake_retrieve", "scan_01")]
    assert stage_outputs(tmp_path / "pool") == stage_outputs(tmp_path / "serial")


def test_threads_per_worker():
    assert threads_per_worker(1, cores=8) == 8
    assert threads_per_worker(3, cores=8) == 2
    assert threads_per_worker(16, cores=8) == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_local_executor_rejects_bad_worker_counts(bad):
    from scan2cad_jrd.errors import InputError

    with pytest.raises(InputError):
        LocalExecutor(workers=bad)
