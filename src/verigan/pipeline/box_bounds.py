"""Certified steering bounds over arbitrary state boxes, stored as they finish and computed on a worker pool.

`StoredBounds` is the ``bounds_fn`` that `verigan.reach.multistep.refine_edges` asks for: (K, 2) state boxes
(p m, θ deg) in, (φ_min, φ_max) out (degrees, over each box × the latent box). Boxes go in consecutive chunks
of `CHUNK`; each chunk's result is stored (`verigan.pipeline.store`) under the sha256 of the network, the
engine settings and the chunk's boxes, as soon as it finishes, so a killed run loses at most the chunks in
flight and a rerun asks the engine only for what is missing. Every box's search is independent of the others
(`verigan.optimize.control_bounds`), so the results depend neither on the workers nor on the chunking, and one
pool of worker processes serves every call (spawning one per call would cost seconds each).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
from collections.abc import Callable

import numpy as np

from verigan._parallel import spans
from verigan.optimize.search import Search
from verigan.pipeline.store import Store, key_of

CHUNK = 32
"""Boxes per stored chunk (and per job of the pool)."""


def _job(args):
    network, lower, upper, search, latent_bound = args
    from verigan.optimize import control_bounds

    r = control_bounds(network, lower, upper, search, latent_bound=latent_bound, chunk=max(1, lower.shape[0]))
    return r.phi_min, r.phi_max


class StoredBounds:
    """Callable ``(lower, upper) -> (phi_min, phi_max)`` over (K, 2) state boxes, stored chunk by chunk.

    Arguments:
        network: (z1, z2, p, θ) -> φ (degrees), one output.
        identity: JSON-able description of the network (its sha256 and conventions), part of every key.
        search: the `verigan.optimize.Search` of every bound; the attribute may be changed between calls (it
            is part of every key). latent_bound: the latent box [-b, b]².
        store: where chunks go; workers: processes (1: in this process).
        progress: called with the number of boxes finished (computed or found) after each chunk.
    """

    def __init__(
        self, network, identity: dict, search: Search, latent_bound: float, store: Store, *, workers: int = 1,
        progress=None,
    ):  # fmt: skip
        self.network, self.search, self.latent_bound = network, search, latent_bound
        self.store, self.workers = store, workers
        self.identity = {"what": "control bounds over state boxes", **identity}
        self.progress: Callable[[int], None] | None = progress
        self.computed = 0
        self.found = 0
        self._pool = None

    def __call__(self, lower, upper):
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        n = lower.shape[0]
        phi_min, phi_max = np.full(n, np.nan), np.full(n, np.nan)
        todo = []
        for sl in spans(n, CHUNK):
            key = key_of(self._settings(), lower[sl], upper[sl])
            chunk = self.store.chunks(key).get(0)
            if chunk is not None and chunk["phi_min"].shape == (sl.stop - sl.start,):
                phi_min[sl], phi_max[sl] = chunk["phi_min"], chunk["phi_max"]
                self.found += sl.stop - sl.start
                self._tick(sl.stop - sl.start)
            else:
                todo.append((sl, key))
        jobs = [(self.network, lower[sl], upper[sl], self.search, self.latent_bound) for sl, _ in todo]
        for k, (lo, hi) in self._run(jobs):
            sl, key = todo[k]
            phi_min[sl], phi_max[sl] = lo, hi
            self.store.open(key, {**self._settings(), "boxes": sl.stop - sl.start})
            self.store.put(key, 0, {"phi_min": lo, "phi_max": hi, "lower": lower[sl], "upper": upper[sl]})
            self.computed += sl.stop - sl.start
            self._tick(sl.stop - sl.start)
        return phi_min, phi_max

    def _settings(self) -> dict:
        return {**self.identity, "latent_bound": self.latent_bound, **self.search.key_fields()}

    def _tick(self, n: int) -> None:
        if self.progress is not None:
            self.progress(n)

    def _run(self, jobs):
        if self.workers == 1 or len(jobs) <= 1:
            for k, job in enumerate(jobs):
                yield k, _job(job)
            return
        if self._pool is None:
            import multiprocessing

            from verigan._parallel import BLAS_THREADS, _exit_with_parent

            for var in BLAS_THREADS:
                os.environ.setdefault(var, "1")
            self._pool = cf.ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_exit_with_parent
            )
        futures = {self._pool.submit(_job, job): k for k, job in enumerate(jobs)}
        try:
            for fut in cf.as_completed(futures):
                yield futures[fut], fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise

    def close(self) -> None:
        """Stop the worker processes."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
