"""The pipeline end to end on tiny stand-in networks: files, reuse, chunk independence, workers, user
dynamics, and a real run killed with SIGKILL then resumed (identical to an uninterrupted run)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline._fixtures import write_problem
from verigan._errors import DependencyError, InputError, ProblemError
from verigan.optimize import control_bounds
from verigan.pipeline import load_problem, run
from verigan.pipeline.bounds_stage import cells
from verigan.pipeline.networks import load_networks
from verigan.pipeline.store import Store
from verigan.reach.cells import load_bounds

FIELDS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged")


def _bounds(out: Path) -> dict:
    table = load_bounds(out / "bounds.npz").table
    return {k: getattr(table, k) for k in FIELDS}


def _same(a: dict, b: dict) -> None:
    for k in FIELDS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_run_writes_report_summary_and_bounds(tmp_path):
    problem = load_problem(write_problem(tmp_path / "p"))
    seen = []
    summary = run(problem, tmp_path / "out", progress=lambda stage, done, total: seen.append((stage, done, total)))
    out = tmp_path / "out"
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["headline"] == summary["headline"]
    h = summary["headline"]
    assert h["p1_cells_inside_safe_set"] == 8  # 4 x 4 over p in [-11, 11]: the outer columns leave |p| <= 10
    assert 0 <= h["p1_safe_cells"] <= 8
    assert set(summary["networks"]) == {"generator", "controller"}
    assert len(summary["networks"]["generator"]["sha256"]) == 64
    assert summary["skipped"] == {"recall": "recall_images = 0", "simulate": "simulate = false"}
    assert summary["bounds"]["chunks"] == 4 and summary["bounds"]["computed_chunks"] == 4
    assert seen[-1] == ("bounds", 16, 16)
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 3 and "tiny" in page
    b = _bounds(out)
    assert (b["phi_min"] <= b["phi_max"]).all()


def test_chunks_are_independent_control_bounds_calls(tmp_path):
    """Each stored chunk equals one control_bounds call on its cells alone (fixed chunking)."""
    problem = load_problem(write_problem(tmp_path / "p", grid=(3, 4), max_splits=10, chunk_size=5))
    run(problem, tmp_path / "out")
    got = _bounds(tmp_path / "out")
    net = load_networks(problem).control
    lower, upper = cells(problem)
    s = problem.settings
    for a in range(0, 12, 5):
        r = control_bounds(net, lower[a : a + 5], upper[a : a + 5], tol=s.tol, max_splits=s.max_splits)
        np.testing.assert_array_equal(got["phi_min"][a : a + 5], r.phi_min)
        np.testing.assert_array_equal(got["phi_max"][a : a + 5], r.phi_max)


def test_rerun_reuses_every_chunk_and_settings_change_the_key(tmp_path):
    path = write_problem(tmp_path / "p")
    first = run(load_problem(path), tmp_path / "out")
    again = run(load_problem(path), tmp_path / "out")
    assert again["bounds"]["computed_chunks"] == 0 and again["bounds"]["reused_chunks"] == 4
    assert again["headline"] == first["headline"]
    other = run(load_problem(write_problem(tmp_path / "p", max_splits=5)), tmp_path / "out")
    assert other["bounds"]["computed_chunks"] == 4 and other["bounds"]["store_key"] != first["bounds"]["store_key"]


def test_workers_give_identical_results(tmp_path):
    problem = load_problem(write_problem(tmp_path / "p", grid=(4, 2), max_splits=8))
    run(problem, tmp_path / "one")
    run(problem, tmp_path / "two", workers=2)
    _same(_bounds(tmp_path / "one"), _bounds(tmp_path / "two"))


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch):
    """Where Ray is not installed (or, here, made unimportable), --ray says how to get it (Ray itself:
    tests/test_ray.py)."""
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, installed or not
    problem = load_problem(write_problem(tmp_path / "p"))
    with pytest.raises(DependencyError, match=r"--ray needs Ray: pip install 'verigan\[ray\]'"):
        run(problem, tmp_path / "out", ray_address="local")


TAXI_AGAIN = """
from verigan.reach.dynamics import successor_boxes as taxi

def successor_boxes(state_lower, state_upper, phi_min, phi_max):
    return taxi(state_lower, state_upper, phi_min, phi_max)

def wrong_shape(state_lower, state_upper, phi_min, phi_max):
    return state_lower[:1], state_upper

def fails(state_lower, state_upper, phi_min, phi_max):
    raise RuntimeError("no model here")
"""


def test_user_dynamics_plug_into_the_successor_graph(tmp_path):
    folder = tmp_path / "p"
    write_problem(folder)
    (folder / "mine.py").write_text(TAXI_AGAIN)
    builtin = run(load_problem(write_problem(folder)), tmp_path / "builtin")
    mine = run(load_problem(write_problem(folder, 'dynamics = "mine.py:successor_boxes"')), tmp_path / "mine")
    assert mine["headline"] == builtin["headline"] and mine["reach"] == builtin["reach"]
    module = run(
        load_problem(write_problem(folder, 'dynamics = "verigan.reach.dynamics:successor_boxes"')), tmp_path / "mod"
    )
    assert module["headline"] == builtin["headline"]
    for func, message in (
        ("wrong_shape", r"returned shapes \(1, 2\)"),
        ("fails", "raised RuntimeError: no model"),
    ):
        problem = load_problem(write_problem(folder, f'dynamics = "mine.py:{func}"'))
        with pytest.raises(ProblemError, match=message):
            run(problem, tmp_path / func)


def test_example_user_dynamics_is_slower_than_the_taxi(tmp_path):
    folder = tmp_path / "p"
    write_problem(folder)
    (folder / "slow.py").write_text(Path("examples/slow_taxi.py").read_text())
    problem = load_problem(write_problem(folder, 'dynamics = "slow.py:successor_boxes"'))
    from verigan.pipeline.reach_stage import user_successor_boxes
    from verigan.reach.dynamics import successor_boxes

    lower, upper = cells(problem)
    phi = np.full(len(lower), 5.0)
    lo, hi = user_successor_boxes(problem, lower, upper, -phi, phi)
    t_lo, t_hi = successor_boxes(lower, upper, -phi, phi)
    assert ((hi[:, 1] - lo[:, 1]) < (t_hi[:, 1] - t_lo[:, 1])).all()  # 3 m/s turns less per step than 5 m/s


def test_missing_embedded_networks_are_a_clear_error(tmp_path, monkeypatch):
    import importlib
    import types

    from verigan.pipeline import embedded_problem

    networks_module = importlib.import_module("verigan.pipeline.networks")  # where the networks are loaded

    (tmp_path / "verigan" / "data" / "models").mkdir(parents=True)  # an installation without the models
    monkeypatch.setattr(networks_module, "resources", types.SimpleNamespace(files=lambda package: tmp_path / package))
    with pytest.raises(InputError, match=r"generator_supervised.nnet: the shipped networks are missing") as e:
        run(embedded_problem(), tmp_path / "out")
    assert "examples/taxi.toml" in e.value.hint


def test_cells_without_a_sound_successor_box_become_unknown():
    from verigan.reach.analysis import usable
    from verigan.reach.cells import ControlTable, Grid, Partition

    part = Partition.from_grid(Grid(np.linspace(-11, 11, 5), np.linspace(-30, 30, 5)))
    lo, hi = np.full(16, -5.0), np.full(16, 5.0)
    lo[3], hi[5], lo[7] = -95.0, 89.9, np.nan  # |φ| ≥ 90°; a turn past 90° within the step; no bounds
    table, unusable = usable(ControlTable(part, lo, hi, lo * 0, hi * 0, np.zeros(16, dtype=bool)))
    assert np.flatnonzero(unusable).tolist() == [3, 5]
    assert np.flatnonzero(table.unknown()).tolist() == [3, 5, 7]
    np.testing.assert_array_equal(table.phi_min[:3], lo[:3])


def _verigan(*args) -> list[str]:
    return [sys.executable, "-c", "import sys; from verigan.cli.main import main; sys.exit(main())", *args]


def test_sigkill_then_resume_equals_an_uninterrupted_run(tmp_path):
    """Kill a real `verigan run` with SIGKILL once some chunks are stored, restart it, compare."""
    # 16 x 8 cells in chunks of 2 with a budget that never converges (tol tiny): 64 chunks, ~30 ms each here
    path = write_problem(tmp_path / "p", grid=(16, 8), chunk_size=2, max_splits=100, tol=1e-12)
    env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _verigan("run", str(path), "--out", str(killed), "--workers", "1"),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    store = Store(killed / "store")
    deadline = time.monotonic() + 60
    n_chunks = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            folders = [f for f in store.root.glob("*") if f.is_dir()] if store.root.is_dir() else []
            n_chunks = sum(len(list(f.glob("chunk-*.npz"))) for f in folders)
            if n_chunks >= 5:
                break
            time.sleep(0.005)
        assert proc.poll() is None, "the run finished before it could be killed: make it longer"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (killed / "summary.json").exists()
    (key,) = [f.name for f in store.root.iterdir() if f.is_dir()]
    stored = store.chunks(key)  # readable after the kill
    assert 5 <= len(stored) < 64
    resumed = subprocess.run(
        _verigan("run", str(path), "--out", str(killed), "--workers", "1"),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["bounds"]["reused_chunks"] >= len(stored) and summary["bounds"]["computed_chunks"] > 0
    whole = tmp_path / "whole"
    reference = run(load_problem(path), whole)
    _same(_bounds(killed), _bounds(whole))
    assert summary["headline"] == reference["headline"]


def test_a_foreign_or_corrupt_chunk_is_named(tmp_path):
    from verigan._errors import StoreError

    problem = load_problem(write_problem(tmp_path / "p"))
    summary = run(problem, tmp_path / "out")
    store = Store(tmp_path / "out" / "store")
    store.put(summary["bounds"]["store_key"], 1, {"phi_min": np.zeros(3)})
    with pytest.raises(StoreError, match="chunk-00001.npz: not a chunk of control bounds"):
        run(problem, tmp_path / "out")
    chunk = dict(np.load(store.folder(summary["bounds"]["store_key"]) / "chunk-00000.npz"))
    chunk["phi_min"] = chunk["phi_max"] + 1.0  # readable, the right shape, but no interval
    store.put(summary["bounds"]["store_key"], 1, chunk)
    with pytest.raises(StoreError, match="chunk-00001.npz: control bounds that are not finite or have phi_min"):
        run(problem, tmp_path / "out")
    (store.folder(summary["bounds"]["store_key"]) / "chunk-00001.npz").write_bytes(b"garbage")
    with pytest.raises(StoreError, match="chunk-00001.npz: unreadable store chunk"):
        run(problem, tmp_path / "out")


def test_every_search_setting_of_the_problem_reaches_the_bounds(tmp_path):
    """The `[settings]` search fields go to `control_bounds` whole (branching and alpha_steps included)."""
    from verigan.optimize import Search

    extra = dict(branching="widest", alpha_steps=0, splits_per_round=2, max_splits=6, chunk_size=5)
    problem = load_problem(write_problem(tmp_path / "p", grid=(3, 4), **extra))
    want = Search(tol=0.01, max_splits=6, branching="widest", alpha_steps=0, splits_per_round=2)
    assert problem.settings.search == want and problem.to_dict()["settings"]["branching"] == "widest"
    summary = run(problem, tmp_path / "out")
    got = _bounds(tmp_path / "out")
    net = load_networks(problem).control
    lower, upper = cells(problem)
    for a in range(0, 12, 5):
        r = control_bounds(net, lower[a : a + 5], upper[a : a + 5], want)
        np.testing.assert_array_equal(got["phi_min"][a : a + 5], r.phi_min)
        np.testing.assert_array_equal(got["gap_max"][a : a + 5], r.gap_max)
    default = run(load_problem(write_problem(tmp_path / "q", grid=(3, 4), max_splits=6, chunk_size=5)), tmp_path / "o2")
    assert default["bounds"]["store_key"] != summary["bounds"]["store_key"]
