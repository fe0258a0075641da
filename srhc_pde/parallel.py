"""Running independent jobs: in this process, on a local process pool, or on a Dask cluster.

Monte Carlo estimates and the field solves of a mission both go through :func:`run_tasks`.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

from .core.errors import ArgumentError

__all__ = ["run_tasks", "progress_bar"]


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
    with ProcessPoolExecutor(max_workers=workers) as pool:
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
