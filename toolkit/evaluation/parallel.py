"""Running evaluation jobs: in this process, on local processes (the default), or on a Dask
distributed cluster (``scheduler="tcp://host:8786"``).

Every job is a pure function of its inputs (:func:`toolkit.evaluation.experiments.evaluate_job`)
and results are put back in job order, so the three ways give identical tables.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from visemecap.errors import InputError

from .experiments import Job, ResultBlock, evaluate_job


def default_workers() -> int:
    """One process per available core."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


#: (fn, items) of the local run in progress: the forked workers inherit it, so a task sends
#: only its index (a job's takes and library pickled were ~0.85 MB, 100 MB for the evaluation)
_SHARED: tuple | None = None


def _run_shared(i: int):
    fn, items = _SHARED
    return fn(items[i])


def _local(fn, jobs: Sequence, workers: int, progress, weight) -> list:
    global _SHARED
    out: list = [None] * len(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            out[i] = fn(job)
            progress(weight(job))
        return out
    # fork: the workers inherit the imported modules (no re-import per worker) and the items;
    # the parent holds no threads or open HDF5 files at this point
    ctx = multiprocessing.get_context("fork")
    _SHARED = (fn, jobs)
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_run_shared, i): i for i in range(len(jobs))}
            for fut in as_completed(futures):
                i = futures[fut]
                out[i] = fut.result()
                progress(weight(jobs[i]))
    finally:
        _SHARED = None
    return out


def _dask(fn, jobs: Sequence, scheduler: str, progress, weight) -> list:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:  # pragma: no cover - installed with the project
        raise InputError(
            "--scheduler needs the 'distributed' package (pip install distributed)"
        ) from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"cannot reach the Dask scheduler at {scheduler} ({exc}); start one "
            f"with 'dask scheduler' and workers with 'dask worker {scheduler}', or "
            f"leave out --scheduler to run on local processes"
        ) from None
    try:
        futures = client.map(fn, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(jobs)
        for fut in dask_completed(futures):
            i = index[fut.key]
            out[i] = fut.result()
            progress(weight(jobs[i]))
        return out
    finally:
        client.close()


def run_tasks(
    fn: Callable,
    items: Sequence,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int], None] | None = None,
    weight: Callable = lambda item: 1,
) -> list:
    """``[fn(item) for item in items]`` on local processes or a Dask cluster, in item order.
    ``fn`` must be a module-level function; ``progress(weight(item))`` after each item."""
    progress = progress or (lambda n: None)
    if scheduler:
        return _dask(fn, items, scheduler, progress, weight)
    return _local(
        fn, items, default_workers() if workers is None else int(workers), progress, weight
    )


def run_jobs(
    jobs: Sequence[Job],
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[ResultBlock]:
    """Evaluate ``jobs``; results in job order.

    Parameters
    ----------
    workers : local processes (default: one per core; 1 = in this process). Ignored with
        ``scheduler``.
    scheduler : address of a Dask distributed scheduler; the cluster's workers then run the jobs.
    progress : called with the number of takes of each finished job.
    """
    return run_tasks(
        evaluate_job, jobs, workers, scheduler, progress, weight=lambda job: len(job.takes)
    )
