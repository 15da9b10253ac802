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
