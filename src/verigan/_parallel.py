"""Independent jobs in worker processes (`in_processes`, `Workers`) or on a Ray cluster (`on_ray`): the one way
verigan uses more than one core, with one contract for both (``fn`` over jobs, results yielded as ``(k, result)``)."""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

from verigan._errors import DependencyError, InputError, VeriganError

BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
RAY_RETRIES = 3

Job = TypeVar("Job")
Result = TypeVar("Result")


def spans(n: int, size: int) -> list[slice]:
    """Consecutive slices of ``size`` items (the last shorter) covering ``range(n)``: the fixed chunks every
    stage stores and computes independently, so that results do not depend on workers or resumption."""
    return [slice(a, min(a + size, n)) for a in range(0, n, size)]


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform has one, else every core): the
    default number of workers of every command."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity (macOS, Windows)
        return os.cpu_count() or 1


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the enclosed products on one BLAS thread, as every worker does (`BLAS_THREADS`); also a decorator.

    A multi-threaded BLAS may sum a product in another order, so without this a bound's last bits would depend
    on how many processes share the work (seen: a threaded sgemm in the bounds kernel). Both BLAS libraries
    are limited: numpy's, and scipy's that the compiled kernels call (imported here so that it is loaded).
    """
    import scipy.linalg.cython_blas  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):
        yield


def in_processes(fn: Callable[[Job], Result], jobs: Sequence[Job], workers: int) -> Iterator[tuple[int, Result]]:
    """Yield ``(k, fn(jobs[k]))`` as jobs finish: in order in this process when ``workers == 1`` or there is
    only one job, else in ``min(workers, len(jobs))`` spawned processes (`Workers`, closed after the jobs)."""
    with Workers(min(workers, len(jobs))) as pool:
        yield from pool.run(fn, jobs)


class Workers:
    """Where independent jobs run, one contract for all: here (one worker, or one job), in ``workers`` spawned
    processes with one BLAS thread each (on a small machine a multi-threaded BLAS mostly waits), started on first
    use and kept until `close` (spawning costs seconds, so a caller with many small batches keeps one), or on the
    Ray cluster at ``ray_address`` (`on_ray`). ``fn`` and the jobs must be picklable unless they run here."""

    def __init__(self, workers: int = 1, ray_address: str | None = None):
        self.workers, self.ray_address = workers, ray_address
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def run(self, fn: Callable[[Job], Result], jobs: Sequence[Job]) -> Iterator[tuple[int, Result]]:
        """Yield ``(k, fn(jobs[k]))`` as jobs finish; an interrupted caller cancels the jobs not started."""
        if self.ray_address is None and (self.workers <= 1 or len(jobs) <= 1):
            for k, job in enumerate(jobs):
                yield k, fn(job)
            return
        if self.ray_address is not None:
            yield from on_ray(fn, jobs, self.ray_address)  # type: ignore[misc]
            return
        if self._pool is None:
            import multiprocessing

            for var in BLAS_THREADS:
                os.environ.setdefault(var, "1")  # inherited by the workers, which import numpy after it is set
            context = multiprocessing.get_context("spawn")
            self._pool = concurrent.futures.ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_exit_with_parent
            )
        futures = {self._pool.submit(fn, job): k for k, job in enumerate(jobs)}
        try:
            for fut in concurrent.futures.as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        """Stop the worker processes (if any were started)."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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


class _Shared:
    """Stands, in a job sent to Ray, for the ``index``-th object that every job holds (sent once)."""

    def __init__(self, index: int):
        self.index = index


def _ray_job(fn: Callable, job, *shared):
    """On a Ray worker: the job with its shared objects put back in, then ``fn``."""
    if isinstance(job, tuple):
        job = tuple(shared[a.index] if isinstance(a, _Shared) else a for a in job)
    return fn(job)


def on_ray(fn: Callable, jobs: Sequence, address: str) -> Iterator[tuple[int, object]]:
    """`in_processes` on a Ray cluster: yield ``(k, fn(jobs[k]))`` as jobs finish.

    ``address`` is what ``ray.init`` takes: ``"local"`` starts a cluster on this machine for this run,
    ``"auto"`` joins the one ``ray start --head`` started here (or ``RAY_ADDRESS``), ``HOST:PORT`` a head
    node's GCS address, ``ray://HOST:10001`` a cluster through Ray Client. A process already connected to
    Ray (``ray.init`` before) keeps its connection. Objects that every job (a tuple) holds, such as the
    network, are put in the object store once. A job whose worker dies (killed, out of memory, node lost) is
    run again, up to `RAY_RETRIES` times; the jobs are pure, so the results do not change. An error raised
    by ``fn`` itself is raised here, as itself.
    """
    ray = require_ray(address)
    if not jobs:
        return
    if not ray.is_initialized():
        try:
            ray.init(address=address, log_to_driver=False)
        except (ConnectionError, ValueError) as e:
            raise InputError(f"--ray {address}: cannot connect to a Ray cluster ({_first_line(e)})") from None
    first = jobs[0]
    shared = []
    if isinstance(first, tuple) and all(isinstance(j, tuple) and len(j) == len(first) for j in jobs):
        shared = [i for i, a in enumerate(first) if all(j[i] is a for j in jobs)]
    refs = [ray.put(first[i]) for i in shared]
    slot = {i: _Shared(n) for n, i in enumerate(shared)}
    remote = ray.remote(max_retries=RAY_RETRIES, retry_exceptions=False)(_ray_job)
    pending = {}
    for k, job in enumerate(jobs):
        sent = tuple(slot.get(i, a) for i, a in enumerate(job)) if shared else job
        pending[remote.remote(fn, sent, *refs)] = k
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            k = pending.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as e:
                if isinstance(e.cause, Exception):
                    raise e.cause from None
                raise
            except ray.exceptions.RayError as e:  # the worker or its node died on every try
                raise VeriganError(
                    f"--ray {address}: job {k} failed {RAY_RETRIES + 1} times on the cluster ({_first_line(e)})",
                    hint="finished work is kept: rerun to resume",
                ) from None
            yield k, result


def require_ray(address: str):
    """The ``ray`` module, once ``address`` is known to be usable: a `DependencyError` where Ray is not
    installed; an `InputError`, in seconds rather than after Ray's minutes of retries, for an address that
    is malformed or where nothing answers. The CLI calls it before any work."""
    try:
        import ray
    except ImportError:
        raise DependencyError(
            "--ray needs Ray: pip install 'verigan[ray]'", hint="or use --workers N on one machine"
        ) from None
    if address in ("local", "auto"):
        return ray
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray {address}: expected local, auto, HOST:PORT or ray://HOST:PORT")
    import socket

    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as e:
        raise InputError(f"--ray {address}: no Ray cluster answers there ({e.strerror or e})") from None
    return ray


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
