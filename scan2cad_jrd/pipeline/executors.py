"""Executors: run item jobs serially, in a local process pool, or on a Dask cluster.

Every executor takes a list of :class:`~scan2cad_jrd.pipeline.jobs.ItemJob` (plain data with file
paths) and calls ``on_result(index, status)`` as items finish; one item's failure never stops the
others (see :func:`~scan2cad_jrd.pipeline.jobs.run_item`). Workers load heavy resources (model,
database) once per process through a :class:`~scan2cad_jrd.pipeline.resources.ResourceCache`.

Threads: each worker process gets ``max(1, cores // workers)`` threads for torch and the BLAS/OpenMP
pools (``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` set before they start), so
N workers never oversubscribe the machine.
"""
from __future__ import annotations

import abc
import concurrent.futures as cf
import functools
import logging
import multiprocessing
import os
import uuid
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Dict, List, Optional, Sequence

import torch

from scan2cad_jrd import deps
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.pipeline.jobs import ItemJob, ItemStatus, failed_status, run_item, write_status
from scan2cad_jrd.pipeline.resources import ResourceCache

logger = logging.getLogger(__name__)

OnResult = Callable[[int, ItemStatus], None]
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def available_cores() -> int:
    """CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int, cores: Optional[int] = None) -> int:
    """``max(1, cores // workers)``."""
    return max(1, (available_cores() if cores is None else cores) // max(1, workers))


def limit_threads(threads: int) -> None:
    """Cap this process's thread pools at ``threads`` (environment for OpenMP/BLAS, and torch)."""
    for var in THREAD_ENV_VARS:
        os.environ[var] = str(threads)
    torch.set_num_threads(threads)


@functools.lru_cache(maxsize=1)
def _process_cache() -> ResourceCache:
    """THE per-process resource cache of a local worker process (documented exception to "no
    module-level mutable state": one cache per worker process is the point, so the model and the
    database load once per process, not once per item)."""
    return ResourceCache()


def _failed_to_start(job: ItemJob, exc: BaseException) -> ItemStatus:
    st = failed_status(job, "worker", type(exc).__name__, str(exc))
    try:
        write_status(job.out_dir, st)
    except OSError as e:
        logger.error("%s: cannot write status.json: %s", job.item.name, e)
    return st


def _local_worker_init(threads: int) -> None:
    limit_threads(threads)


def _local_task(job: ItemJob) -> ItemStatus:
    return run_item(job, _process_cache())


class WorkerCrashed(RuntimeError):
    """The process running an item died (recorded as the item's error type)."""


class Executor(abc.ABC):
    """Runs item jobs; :meth:`run` returns their statuses in job order."""

    workers: int = 1

    @abc.abstractmethod
    def run(self, jobs: Sequence[ItemJob], on_result: Optional[OnResult] = None) -> List[ItemStatus]:
        """Run every job; call ``on_result(i, status)`` as each finishes."""

    def describe(self) -> Dict[str, object]:
        """A JSON-able description (written to pipeline.resolved.json)."""
        return {"executor": type(self).__name__, "workers": self.workers}


class SerialExecutor(Executor):
    """One item after another in this process (debugging, tests, ``--workers 1``)."""

    def __init__(self) -> None:
        self.workers = 1
        self.cache = ResourceCache()

    def run(self, jobs: Sequence[ItemJob], on_result: Optional[OnResult] = None) -> List[ItemStatus]:
        out: List[ItemStatus] = []
        for i, job in enumerate(jobs):
            st = run_item(job, self.cache)
            out.append(st)
            if on_result:
                on_result(i, st)
        return out


class LocalExecutor(Executor):
    """A pool of ``workers`` processes (``spawn`` start method) on this machine.

    At most ``workers`` items are in flight, so a worker process that dies (segfault, out of
    memory, killed) takes down only the items it and its siblings were running: those are retried
    one at a time in a fresh single-process pool, and an item that kills its worker again is
    recorded as failed (``WorkerCrashed``) while the batch goes on.
    """

    def __init__(self, workers: int = 1, threads: Optional[int] = None) -> None:
        if not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers must be a positive integer, got {workers!r}")
        self.workers = workers
        self.threads = threads_per_worker(workers) if threads is None else max(1, int(threads))

    def describe(self) -> Dict[str, object]:
        return {**super().describe(), "threads_per_worker": self.threads, "start_method": "spawn"}

    def _pool(self, n: int) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_local_worker_init, initargs=(self.threads,))

    def _isolated(self, job: ItemJob) -> ItemStatus:
        pool = self._pool(1)
        try:
            return pool.submit(_local_task, job).result()
        except BrokenProcessPool:
            logger.error("%s: its worker process died twice; recorded as failed", job.item.name)
            return _failed_to_start(job, WorkerCrashed(
                "the worker process running this item died (crash, out of memory or killed)"))
        except Exception as e:
            return _failed_to_start(job, e)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def run(self, jobs: Sequence[ItemJob], on_result: Optional[OnResult] = None) -> List[ItemStatus]:
        if not jobs:
            return []
        results: Dict[int, ItemStatus] = {}
        queue = list(range(len(jobs)))[::-1]

        def finish(i: int, st: ItemStatus) -> None:
            results[i] = st
            if on_result:
                on_result(i, st)

        pool = self._pool(min(self.workers, max(1, len(jobs))))
        try:
            in_flight: Dict[cf.Future, int] = {}
            while queue or in_flight:
                while queue and len(in_flight) < self.workers:
                    i = queue.pop()
                    in_flight[pool.submit(_local_task, jobs[i])] = i
                done, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
                broken = False
                for fut in done:
                    try:
                        st = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    except Exception as e:  # the job could not even start (e.g. unpicklable): this item only
                        st = _failed_to_start(jobs[in_flight[fut]], e)
                    finish(in_flight.pop(fut), st)
                if broken:
                    suspects = sorted(in_flight.values())
                    logger.warning("a worker process died; retrying %d item(s) one at a time", len(suspects))
                    pool.shutdown(wait=True, cancel_futures=True)
                    in_flight = {}
                    for i in suspects:
                        finish(i, self._isolated(jobs[i]))
                    pool = self._pool(min(self.workers, max(1, len(queue))))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return [results[i] for i in range(len(jobs))]


# ------------------------------------------------------------------------------------------------
# Dask

_DASK_PLUGIN = "scan2cad-resources"


def _make_worker_plugin(threads: int):
    distributed = deps.distributed()

    class ResourcePlugin(distributed.WorkerPlugin):
        """Gives each Dask worker one ResourceCache and caps its thread pools."""

        name = _DASK_PLUGIN

        def __init__(self, threads: int) -> None:
            self.threads = threads
            self.cache: Optional[ResourceCache] = None

        def setup(self, worker) -> None:
            limit_threads(self.threads)
            self.cache = ResourceCache()

    return ResourcePlugin(threads)


def _dask_task(job: ItemJob) -> ItemStatus:
    distributed = deps.distributed()
    worker = distributed.get_worker()
    plugin = worker.plugins.get(_DASK_PLUGIN)
    cache = getattr(plugin, "cache", None) or ResourceCache()
    return run_item(job, cache)


class DaskExecutor(Executor):
    """Items as tasks on a Dask cluster: ``scheduler_address`` or a LocalCluster made here.

    Jobs and results travel as plain data with file paths, so workers must see the same file
    system (shared disk). Each worker loads the model/database once (a worker plugin holding a
    ResourceCache). Needs ``dask[distributed]`` (DependencyError with the install hint otherwise).
    ``connect_timeout`` : seconds to wait for ``scheduler_address`` to answer; an unreachable
    scheduler is an InputError naming the address, raised before any item is submitted.
    """

    def __init__(self, scheduler_address: Optional[str] = None, workers: int = 2,
                 threads: Optional[int] = None, connect_timeout: float = 10.0) -> None:
        deps.distributed()  # DependencyError with the install hint before anything runs
        if not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers must be a positive integer, got {workers!r}")
        if not connect_timeout > 0:
            raise InputError(f"connect_timeout must be > 0 seconds, got {connect_timeout!r}")
        self.connect_timeout = float(connect_timeout)
        self.scheduler_address = scheduler_address
        self.workers = workers
        self.threads = threads_per_worker(workers) if threads is None else max(1, int(threads))

    def describe(self) -> Dict[str, object]:
        return {**super().describe(), "scheduler": self.scheduler_address or "LocalCluster",
                "threads_per_worker": self.threads}

    def run(self, jobs: Sequence[ItemJob], on_result: Optional[OnResult] = None) -> List[ItemStatus]:
        if not jobs:
            return []
        distributed = deps.distributed()
        cluster = None
        if self.scheduler_address:
            try:
                client = distributed.Client(self.scheduler_address, timeout=f"{self.connect_timeout}s")
            except (OSError, TimeoutError) as e:
                raise InputError(f"cannot reach the Dask scheduler at {self.scheduler_address} within "
                                 f"{self.connect_timeout:g} s ({e}); check --scheduler and that the scheduler "
                                 "is running, or leave --scheduler out to start a local cluster") from None
        else:
            cluster = distributed.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None, silence_logs=logging.WARNING)
            client = distributed.Client(cluster)
        try:
            client.register_plugin(_make_worker_plugin(self.threads))
            run_id = uuid.uuid4().hex[:8]
            futures = {client.submit(_dask_task, job, pure=False, key=f"scan2cad-{run_id}-{job.item.name}"): i
                       for i, job in enumerate(jobs)}
            results: Dict[int, ItemStatus] = {}
            for fut in distributed.as_completed(futures):
                i = futures[fut]
                try:
                    st = fut.result()
                except Exception as e:  # KilledWorker, lost worker, ...: this item only
                    st = _failed_to_start(jobs[i], e)
                results[i] = st
                if on_result:
                    on_result(i, st)
            return [results[i] for i in range(len(jobs))]
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
