"""Independent jobs in worker processes, the one way verigan uses more than one core."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence

BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def in_processes(fn: Callable, jobs: Sequence, workers: int) -> Iterator[tuple[int, object]]:
    """Yield ``(k, fn(jobs[k]))`` as jobs finish: in order in this process when ``workers == 1``, else in
    ``workers`` spawned processes with one BLAS thread each (on a small machine a multi-threaded BLAS mostly
    waits). ``fn`` and the jobs must be picklable for more than one worker."""
    if workers == 1:
        for k, job in enumerate(jobs):
            yield k, fn(job)
        return
    import concurrent.futures as cf
    import multiprocessing

    for var in BLAS_THREADS:
        os.environ.setdefault(var, "1")  # inherited by the workers, which import numpy after it is set
    with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(fn, job): k for k, job in enumerate(jobs)}
        for fut in cf.as_completed(futures):
            yield futures[fut], fut.result()
