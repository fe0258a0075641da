"""Running independent jobs: in this process, on a local process pool, or on a Dask cluster.

Monte Carlo estimates and the field solves of a mission both go through :func:`run_tasks`.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from .core.errors import ArgumentError

__all__ = ["run_tasks", "progress_bar", "solve_threads", "one_thread_each", "THREADS_ENV"]

#: Environment variable: the threads one process's solve may use (:func:`solve_threads`). The
#: package's process pools start their workers with 1 (:func:`one_thread_each`): its processes
#: already share the cores.
THREADS_ENV = "SRHC_PDE_THREADS"


def solve_threads() -> int:
    """The threads a solve in this process may use: :data:`THREADS_ENV` if set, 1 in a Dask
    worker, else the CPUs this process may run on."""
    value = os.environ.get(THREADS_ENV, "").strip()
    if value:
        try:
            return max(1, int(value))
        except ValueError:
            raise ArgumentError(f"environment variable {THREADS_ENV}={value!r}: give a whole number of threads, "
                                "e.g. 1") from None
    if "distributed" in sys.modules:  # a Dask worker's tasks share its process's cores
        try:
            sys.modules["distributed"].get_worker()
            return 1
        except (ValueError, AttributeError):
            pass
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def one_thread_each() -> None:
    """A process pool's worker initializer: the worker's solves use one thread (:func:`solve_threads`)."""
    os.environ[THREADS_ENV] = "1"


def run_tasks(func, jobs: list, workers: int = 1, scheduler=None):
    """Yield ``func(job)`` for every job, in order: in this process, on a local process pool
    (``workers > 1``), or on a Dask distributed cluster (``scheduler``: an address such as
    ``tcp://host:8786`` or a ``distributed.Client``; needs the ``cluster`` extra)."""
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise ArgumentError("a Dask scheduler needs the optional 'cluster' extra: pip install 'srhc-pde[cluster]'") from None
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        try:
            futures = client.map(func, jobs, pure=False)
            for fut in futures:
                yield fut.result()
        finally:
            if client is not scheduler:
                client.close()
        return
    workers = max(1, min(int(workers), len(jobs), os.cpu_count() or 1))
    if workers == 1:
        yield from map(func, jobs)
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=one_thread_each) as pool:
        yield from pool.map(func, jobs, chunksize=max(1, len(jobs) // (8 * workers)))


def progress_bar(say, label: str):
    """A progress callback that reports every 10 % of the tasks (and the elapsed time)."""
    t0 = time.perf_counter()
    last = [-1]

    def report(done, total):
        tenth = int(10 * done / total)
        if tenth != last[0]:
            last[0] = tenth
            say(f"{label}: [{'#' * tenth}{'.' * (10 - tenth)}] {done}/{total} tasks, {time.perf_counter() - t0:.0f} s")

    return report
