"""``OUT/.run.lock``: one run per output folder, even when two start at the same instant."""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import socket
import time

import pytest

from scan2cad_jrd.errors import InputError
from scan2cad_jrd.pipeline.runner import LOCK_NAME, run_lock

TRIALS = 500


def _racer(out, barrier, inside, overlaps, entered, trials):
    for _ in range(trials):
        barrier.wait()
        try:
            with run_lock(out):
                with inside.get_lock():
                    inside.value += 1
                    if inside.value > 1:
                        overlaps.value += 1
                entered.value += 1
                time.sleep(0.002)
                with inside.get_lock():
                    inside.value -= 1
        except InputError:
            pass
        barrier.wait()


def test_two_processes_released_together_are_never_both_inside(tmp_path):
    ctx = mp.get_context("fork")
    barrier = ctx.Barrier(2)
    inside, overlaps = ctx.Value("i", 0), ctx.Value("i", 0)
    entered = [ctx.Value("i", 0, lock=False), ctx.Value("i", 0, lock=False)]
    procs = [ctx.Process(target=_racer, args=(tmp_path, barrier, inside, overlaps, entered[k], TRIALS))
             for k in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=300)
    assert all(p.exitcode == 0 for p in procs)
    assert overlaps.value == 0
    total = entered[0].value + entered[1].value
    assert TRIALS <= total <= 2 * TRIALS  # each trial: at least one of the two got in
    assert not (tmp_path / LOCK_NAME).exists()


def test_owner_is_recorded_and_a_live_holder_refuses(tmp_path):
    with run_lock(tmp_path) as path:
        owner = json.loads(path.read_text())
        assert owner["pid"] == os.getpid() and owner["host"] == socket.gethostname()
        assert abs(owner["started"] - time.time()) < 60
        with pytest.raises(InputError, match=f"another run .*pid {os.getpid()}"):
            with run_lock(tmp_path):
                pass
    assert not path.exists()


def test_lock_file_of_a_dead_run_is_taken_over(tmp_path):
    # a killed run leaves the file behind, but no process holds the lock any more
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 999999999, "host": socket.gethostname(), "started": 0}))
    with run_lock(tmp_path) as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()
