"""`verigan bounds --workers 2` killed with SIGKILL partway (the whole process group, or the parent alone with
its workers orphaned), then rerun: the cells in its store are kept and not recomputed, the --out file written
so far is whole and kept, orphaned workers exit by themselves without writing, and the result equals an
uninterrupted run. A file damaged some other way is one line naming it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests._cli import bounds_args
from tests._nets import random_network
from verigan.networks import save_nnet
from verigan.reach.cells import load_bounds

KEYS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits_min", "n_splits_max")
N_THETA = 8
TIMEOUT = 180  # seconds: generous, for a loaded machine; the runs take a few seconds here

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc to find workers")


def _cmd(net: Path, out: Path, n_p: int) -> list[str]:
    # tol 1e-12 never converges: every cell spends its whole budget, so cells finish steadily
    options = ("--max-splits", "60", "--tol", "1e-12", "--workers", "2", "--chunk", "2")
    return [sys.executable, "-m", "verigan.cli.main", *bounds_args(net, out, (n_p, N_THETA), *options)]


def _arrays(out: Path) -> dict[str, np.ndarray]:
    with np.load(out) as d:
        return {k: d[k].copy() for k in KEYS}


def _stored(out: Path) -> int:
    """Cells finished in ``out`` (0 while it does not exist yet; it is replaced atomically, never half-written)."""
    try:
        with np.load(out) as d:
            return int(np.isfinite(d["phi_min"]).sum())
    except FileNotFoundError:
        return 0


def _store(out: Path) -> Path:
    return out.with_name(f"{out.stem}_store")


def _in_store(out: Path) -> int:
    """Cells finished in the store beside ``out`` (its chunks are written atomically, never half-written)."""
    return sum(int(np.load(p)["phi_min"].size) for p in _store(out).rglob("chunk-*.npz"))


def _files(folder: Path) -> list:
    return sorted((str(p), p.read_bytes()) for p in folder.rglob("*") if p.is_file())


def _group(pgid: int) -> set[int]:
    """Live (not zombie) processes of process group ``pgid``."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        state, _ppid, pgrp = stat.rsplit(")", 1)[1].split()[:3]
        if int(pgrp) == pgid and state != "Z":
            pids.add(int(entry.name))
    return pids


def _wait_until_gone(pgid: int) -> set[int]:
    deadline = time.monotonic() + 60
    while (left := _group(pgid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    """A small random network and, per grid, the arrays of an uninterrupted run with the same command."""
    root = tmp_path_factory.mktemp("kill")
    net = root / "full.nnet"
    save_nnet(random_network(np.random.default_rng(20211003), [4, 10, 10, 2]), net)
    references: dict[int, dict] = {}

    def reference(n_p: int) -> dict:
        if n_p not in references:
            out = root / f"whole-{n_p}.npz"
            done = subprocess.run(_cmd(net, out, n_p), capture_output=True, text=True, timeout=TIMEOUT)
            assert done.returncode == 0, done.stderr
            references[n_p] = _arrays(out)
        return references[n_p]

    return net, reference


def _kill_partway(net: Path, out: Path, whole_group: bool) -> tuple[int, int]:
    """Start `verigan bounds` in its own session, SIGKILL it once ``out`` holds some but not all cells.

    Returns ``(n_p, cells in out, cells in the store)``. A machine fast enough to finish before the first save
    gets a bigger grid; if even the biggest finishes first the test fails (a kill that came too late proves
    nothing).
    """
    import shutil

    for n_p in (16, 32, 64):
        n_cells = n_p * N_THETA
        out.unlink(missing_ok=True)
        shutil.rmtree(_store(out), ignore_errors=True)
        proc = subprocess.Popen(
            _cmd(net, out, n_p), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        pgid = proc.pid  # start_new_session: the CLI leads its own group, which its workers join
        try:
            deadline = time.monotonic() + TIMEOUT
            while proc.poll() is None and not 0 < _stored(out) < n_cells:
                assert time.monotonic() < deadline, "no cell was written in time"
                time.sleep(0.005)
            if proc.poll() is not None:
                assert proc.returncode == 0
                continue  # finished before any partial save: try a bigger grid
            workers = _group(pgid) - {proc.pid}
            assert len(workers) >= 2, workers  # the two spawned workers (and the resource tracker)
            if whole_group:
                os.killpg(pgid, signal.SIGKILL)
            else:
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
            assert proc.returncode == -signal.SIGKILL
            if not whole_group:
                # orphaned workers: they must exit by themselves, and write nothing meanwhile
                before = _files(out.parent)
                left = _wait_until_gone(pgid)
                assert not left, f"orphaned workers {sorted(left)} still running 60 s after their parent died"
                assert _files(out.parent) == before
        finally:
            if _group(pgid):
                os.killpg(pgid, signal.SIGKILL)
        assert not _wait_until_gone(pgid)
        stored, in_store = _stored(out), _in_store(out)
        if in_store < n_cells:
            assert stored <= in_store  # --out is written from finished chunks
            return n_p, stored, in_store
    pytest.fail("every run finished before it could be killed: make the grid bigger")


@pytest.mark.parametrize("whole_group", [True, False], ids=["group", "parent-only"])
def test_sigkill_then_resume_keeps_stored_cells_and_equals_an_uninterrupted_run(tmp_path, problem, whole_group):
    """A hard kill loses at most the chunks not yet stored: the rerun computes exactly the missing ones."""
    net, reference = problem
    out = tmp_path / "b.npz"
    n_p, stored, in_store = _kill_partway(net, out, whole_group)
    n_cells = n_p * N_THETA
    assert 0 < stored < n_cells
    load_bounds(out)  # a whole, valid bounds file after the kill
    before = _arrays(out)
    kept = np.isfinite(before["phi_min"])
    resumed = subprocess.run(_cmd(net, out, n_p), capture_output=True, text=True, timeout=TIMEOUT)
    assert resumed.returncode == 0, resumed.stderr
    assert "Traceback" not in resumed.stderr
    # timing-independent evidence: the rerun read the stored cells and computed only the others
    assert f"{n_cells - in_store} cells to compute ({in_store} already in {_store(out)})" in resumed.stderr
    assert f"computed {n_cells - in_store} cells in" in resumed.stderr
    after = _arrays(out)
    whole = reference(n_p)
    for key in KEYS:
        np.testing.assert_array_equal(after[key][kept], before[key][kept], err_msg=key)  # kept as they were
        np.testing.assert_array_equal(after[key], whole[key], err_msg=key)


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_result_file_is_one_line_naming_it(tmp_path, problem, damage):
    """The CLI replaces --out atomically, so a kill cannot damage it; a file damaged otherwise is refused in one
    line that names it (exit code 2), not with a traceback, and nothing is overwritten."""
    net, reference = problem
    out = tmp_path / "b.npz"
    reference(16)  # the uninterrupted run's file is a real one to damage
    good = (net.parent / "whole-16.npz").read_bytes()
    out.write_bytes(good[: len(good) // 2] if damage == "truncated" else b"not an npz file")
    damaged = out.read_bytes()
    done = subprocess.run(_cmd(net, out, 16), capture_output=True, text=True, timeout=TIMEOUT)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"verigan: error: {out}: not a readable .npz bounds file"), lines
    assert out.read_bytes() == damaged
