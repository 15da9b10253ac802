"""Independent jobs in worker processes, the one way verigan uses more than one core."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

Job = TypeVar("Job")
Result = TypeVar("Result")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform has one, else every core): the
    default number of workers of every command."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return os.cpu_count() or 1


def in_processes(fn: Callable[[Job], Result], jobs: Sequence[Job], workers: int) -> Iterator[tuple[int, Result]]:
    """Yield ``(k, fn(jobs[k]))`` as jobs finish: in order in this process when ``workers == 1`` or there is
    only one job, else in ``min(workers, len(jobs))`` spawned processes with one BLAS thread each (on a small
    machine a multi-threaded BLAS mostly waits). ``fn`` and the jobs must be picklable for more than one
    worker."""
    workers = min(workers, len(jobs))
    if workers <= 1:
        for k, job in enumerate(jobs):
            yield k, fn(job)
        return
    import concurrent.futures as cf
    import multiprocessing

    for var in BLAS_THREADS:
        os.environ.setdefault(var, "1")  # inherited by the workers, which import numpy after it is set
    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(workers, mp_context=context, initializer=_exit_with_parent) as pool:
        futures = {pool.submit(fn, job): k for k, job in enumerate(jobs)}
        for fut in cf.as_completed(futures):
            yield futures[fut], fut.result()


def _exit_with_parent() -> None:
    """In a worker: end this process as soon as its parent dies.

    A parent killed with SIGKILL never tells its pool to stop, and a worker would wait on the job queue
    forever (the queue's pipe stays open in the workers themselves). The parent's sentinel is a pipe only
    the parent holds open: it becomes readable when the parent is gone.
    """
    import multiprocessing
    import multiprocessing.connection

    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch():
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="verigan-parent-watch", daemon=True).start()
