"""The Dask executor on a LocalCluster(n_workers=2, threads_per_worker=1, processes=True) gives the
same outputs as the local executor, isolates failures and loads the database once per worker."""
from __future__ import annotations

import os

import pytest

from scan2cad_jrd.pipeline.executors import DaskExecutor, SerialExecutor, threads_per_worker
from scan2cad_jrd.pipeline.runner import RunOptions, run_batch
from scan2cad_jrd.testing.pipeline import make_registry, make_scans, stage_outputs, write_pipeline
from scan2cad_jrd.testing.runlog import read_runlog
from scan2cad_jrd.testing.shapes import box_source

distributed = pytest.importorskip("distributed", reason="dask[distributed] is an optional dependency")


def test_dask_matches_local_and_loads_resources_once_per_worker(tmp_path, monkeypatch):
    from scan2cad_jrd.testing.json_database import write_test_database

    monkeypatch.setenv("S2C_TEST_RUNLOG", str(tmp_path / "runlog.txt"))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    make_scans(tmp_path / "scans", 5, bad=(3,))
    db = write_test_database(tmp_path / "db.json", [box_source()])
    pipe = write_pipeline(tmp_path / "p.toml", ["copy", "stats", "fake_retrieve"])
    opts = RunOptions(progress=False, resources={"database": db}, write_index=False)
    local = run_batch([tmp_path / "scans"], tmp_path / "local", pipeline=pipe, registry=make_registry(),
                      executor=SerialExecutor(), options=opts)
    n = len(read_runlog(tmp_path / "runlog.txt"))

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        ex = DaskExecutor(scheduler_address=cluster.scheduler_address, workers=2)
        dask = run_batch([tmp_path / "scans"], tmp_path / "dask", pipeline=pipe, registry=make_registry(),
                         executor=ex, options=opts)
    finally:
        cluster.close()
    assert [(s.item, s.ok) for s in dask.statuses] == [(s.item, s.ok) for s in local.statuses]
    bad = dask.statuses[3]
    assert not bad.ok and bad.error["stage"] == "copy" and bad.error["type"] == "InputError"
    assert stage_outputs(tmp_path / "dask") == stage_outputs(tmp_path / "local")
    runs = (tmp_path / "runlog.txt").read_text().splitlines()[n:]
    worker_pids = {line.split()[2] for line in runs}
    assert str(os.getpid()) not in worker_pids and 1 <= len(worker_pids) <= 2
    loads = [line for line in runs if line.startswith("load_database")]
    want = str(threads_per_worker(2))
    assert all(line.split()[3:] == [want, want] for line in runs)  # each worker's thread pools capped
    assert sum(line.startswith("fake_retrieve") for line in runs) == 4
    assert 1 <= len(loads) <= len(worker_pids)  # once per worker process, not once per item


def test_missing_dask_is_a_dependency_error_with_the_install_hint(monkeypatch):
    import sys

    from scan2cad_jrd.errors import DependencyError

    monkeypatch.setitem(sys.modules, "distributed", None)  # makes `import distributed` fail
    with pytest.raises(DependencyError, match=r'pip install "scan2cad_jrd\[distributed\]"'):
        DaskExecutor(workers=2)
