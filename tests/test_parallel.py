"""`verigan._parallel`: the default worker count, and jobs run here when one process is all they can use."""

import os

import pytest

from verigan._parallel import available_cores, in_processes


def test_available_cores_is_this_process_affinity(monkeypatch):
    if hasattr(os, "sched_getaffinity"):
        assert available_cores() == len(os.sched_getaffinity(0)) >= 1
        monkeypatch.delattr(os, "sched_getaffinity")
    monkeypatch.setattr(os, "cpu_count", lambda: 7)
    assert available_cores() == 7
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert available_cores() == 1


@pytest.mark.parametrize("workers", [1, 4])
def test_a_single_job_runs_in_this_process_for_any_workers(workers):
    assert list(in_processes(lambda _: os.getpid(), ["job"], workers)) == [(0, os.getpid())]


def test_no_jobs_give_nothing():
    assert list(in_processes(os.getpid, [], 4)) == []


def test_the_engine_runs_on_one_blas_thread_whatever_the_caller_allows(monkeypatch):
    """A threaded BLAS may sum in another order: `maximize` (every control bound), `certified_distance` and the
    ACAS Xu search run their products on one thread, as the workers do, so a bound's bits do not depend on the
    number of processes."""
    import numpy as np
    from threadpoolctl import threadpool_info, threadpool_limits

    import verigan.optimize.bab as bab
    from tests._nets import random_network

    seen = []
    real = bab.objective_upper

    def spy(*args, **kwargs):
        seen.extend(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")
        return real(*args, **kwargs)

    monkeypatch.setattr(bab, "objective_upper", spy)
    net = random_network(np.random.default_rng(0), [3, 8, 8, 1])
    with threadpool_limits(2, user_api="blas"):
        bab.maximize(net, -np.ones((2, 3)), np.ones((2, 3)), np.ones(1), max_splits=5)
        outside = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert seen and set(seen) == {1}
    assert set(outside) == {2}  # the caller's setting is given back


def test_every_engine_entry_runs_on_one_blas_thread():
    import verigan.optimize.bab as bab
    import verigan.recall.distance as distance
    import verigan.verify.search as search

    for fn in (bab.maximize, distance.certified_distance, search.search):
        assert getattr(fn, "__wrapped__", None) is not None, fn.__qualname__  # wrapped by one_blas_thread
