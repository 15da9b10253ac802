"""``verigan reach --method paper|subcell|unrolled``: from a network, results file, resume, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from tests._cli import one_line_error
from tests.reach._closedloop import steering_network
from tests.reach._tables import grid, linear_table, write_bounds
from verigan.cli.main import main
from verigan.networks import save_nnet
from verigan.reach import multistep, p2
from verigan.reach.cells import ControlTable, Grid, Partition


@pytest.fixture
def small_net(tmp_path, rng):
    net = steering_network(rng, hidden=6)
    path = tmp_path / "steer.nnet"
    save_nnet(net, path)
    return path, net


def _args(net_path, out, *extra):
    return [
        "reach", "--network", str(net_path), "--nnet-normalization", "ignore", "--grid", "8", "8",
        "--max-splits", "100", "--workers", "1", "--no-figures", "--out", str(out), *extra,
    ]  # fmt: skip


def test_unrolled_from_a_network_writes_the_contract_and_matches_the_core(tmp_path, small_net, capsys):
    path, net = small_net
    out = tmp_path / "reach.npz"
    assert (
        main(_args(path, out, "--method", "unrolled", "--steps-per-edge", "2", "--max-level", "1", "--budget", "inf"))
        == 0
    )
    text = capsys.readouterr().out
    assert "P2 fixed point over 2-step edges" in text or "P2 over 2-step edges" in text
    r = np.load(out)
    assert str(r["method"]) == "unrolled" and int(r["steps_per_edge"]) == 2
    assert r["safe"].shape == (8, 8) and r["safe"].dtype == bool
    k = r["reach"].shape[0]
    assert r["reach"].shape == (k, 8, 8) and r["times"].tolist() == [2 * i for i in range(k)]
    assert int(r["converged_step"]) in (-1, *r["times"].tolist())
    # the same as the core on the same table and engine settings
    from verigan.optimize import control_bounds

    g = Grid(np.linspace(-11, 11, 9), np.linspace(-30, 30, 9))
    part = Partition.from_grid(g)

    def bounds_fn(lo, hi):
        out_ = control_bounds(net, lo, hi, latent_bound=0.8, tol=1e-4, max_splits=100)
        return out_.phi_min, out_.phi_max

    lo, hi = bounds_fn(part.lower, part.upper)
    n = part.n_cells
    table = ControlTable(part, lo, hi, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool))
    init = p2.initial_set(part, [-10.0, -10.0], [10.0, 10.0])
    assert r["pieces"].tolist() == [2, 8] and int(r["graph_level"]) in (1, 2)  # the defaults (auto level)
    core = multistep.refine_edges(
        table, bounds_fn, init, steps=2, max_level=1, graph_level=int(r["graph_level"]), pieces=(2, 8)
    )
    assert np.array_equal(core.p1.safe.reshape(8, 8), r["safe"])
    assert np.array_equal(core.p2.reach.reshape(-1, 8, 8), r["reach"])
    assert np.array_equal(r["phi_min"].ravel(), lo)


def test_an_interrupted_run_resumes_from_its_store_with_identical_results(tmp_path, small_net, monkeypatch):
    path, _ = small_net
    from verigan.pipeline import box_bounds

    full = tmp_path / "full.npz"
    assert main(_args(path, full, "--method", "subcell", "--max-level", "1")) == 0
    real, calls = box_bounds._job, []

    def dies_after_some(job):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt
        return real(job)

    out = tmp_path / "again.npz"
    monkeypatch.setattr(box_bounds, "_job", dies_after_some)
    assert main(_args(path, out, "--method", "subcell", "--max-level", "1")) not in (0, 2)  # interrupted
    assert not out.exists()

    def stored():
        return len(list((tmp_path / "again_store").rglob("chunk-*.npz")))

    assert stored() == 3  # the finished chunks are kept
    counted = []
    monkeypatch.setattr(box_bounds, "_job", lambda job: counted.append(1) or real(job))
    assert main(_args(path, out, "--method", "subcell", "--max-level", "1")) == 0
    a, b = np.load(full), np.load(out)
    assert len(counted) == stored() - 3
    for key in a.files:
        if key not in ("refine_seconds", "budget", "network_file"):
            assert np.array_equal(a[key], b[key]), key


def test_method_paper_is_the_default_with_bounds_and_changes_nothing(tmp_path, capsys):
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    t = linear_table(g, widen=1.0)
    path = write_bounds(tmp_path / "b.npz", g, t.phi_min.reshape(g.shape), t.phi_max.reshape(g.shape))
    base = ["reach", "--bounds", str(path), "--no-figures"]
    assert main([*base, "--out", str(tmp_path / "a.npz")]) == 0
    assert main([*base, "--method", "paper", "--out", str(tmp_path / "b2.npz")]) == 0
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b2.npz")
    assert set(a.files) == set(b.files) and str(a["method"]) == "paper"
    assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert a["times"].tolist() == list(range(a["reach"].shape[0]))


def test_method_refusals_are_one_line(tmp_path, small_net, capsys):
    path, _ = small_net
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 4))
    t = linear_table(g)
    bounds = write_bounds(tmp_path / "b.npz", g, t.phi_min.reshape(g.shape), t.phi_max.reshape(g.shape))
    out = ["--out", str(tmp_path / "r.npz")]
    one_line_error(capsys, ["reach", *out], "give --bounds")
    one_line_error(
        capsys, ["reach", "--bounds", str(bounds), "--method", "subcell", *out], "--method subcell needs --network"
    )
    one_line_error(
        capsys, _args(path, tmp_path / "r.npz", "--method", "subcell", "--steps-per-edge", "2"), "--steps-per-edge 2"
    )
    one_line_error(capsys, ["reach", "--network", str(path), *out], "needs --grid")
    one_line_error(
        capsys, ["reach", "--bounds", str(bounds), "--network", str(path), "--grid", "4", "4", *out], "--grid goes with"
    )
    one_line_error(
        capsys, _args(path, tmp_path / "r.npz", "--method", "unrolled", "--refine", "1"), "--refine goes with"
    )
    one_line_error(capsys, _args(path, tmp_path / "r.npz", "--p-range", "3", "1"), "--p-range 3 1")
    assert not (tmp_path / "r.npz").exists()


def test_sub_cells_can_have_their_own_engine_budget(tmp_path, small_net):
    import json

    path, _ = small_net
    out = tmp_path / "r.npz"
    args = _args(path, out, "--method", "subcell", "--max-level", "1", "--sub-tol", "0.01", "--sub-max-splits", "5")
    assert main(args) == 0
    engine = json.loads(str(np.load(out)["engine"]))
    assert engine["table"] == {"tol": 1e-4, "max_splits": 100}
    assert engine["sub"]["tol"] == 0.01 and engine["sub"]["max_splits"] == 5


def test_paper_from_a_network_is_paper_from_its_table(tmp_path, small_net):
    path, _ = small_net
    out = tmp_path / "net.npz"
    assert main(_args(path, out, "--method", "paper")) == 0
    r = np.load(out)
    g = grid(p=(-11, 11, 8), theta=(-30, 30, 8))
    table = write_bounds(tmp_path / "t.npz", g, r["phi_min"], r["phi_max"])
    assert main(["reach", "--bounds", str(table), "--no-figures", "--out", str(tmp_path / "tab.npz")]) == 0
    s = np.load(tmp_path / "tab.npz")
    for key in ("safe", "failing", "reach", "converged_step", "times", "left_grid", "reached_unknown"):
        assert np.array_equal(r[key], s[key]), key


def test_sets_level_intersects_finer_sets_and_is_recorded(tmp_path, small_net):
    path, _ = small_net
    plain, finer = tmp_path / "plain.npz", tmp_path / "finer.npz"
    common = ("--method", "subcell", "--max-level", "1", "--graph-level", "1")
    assert main(_args(path, plain, *common)) == 0
    assert main(_args(path, finer, *common, "--sets-level", "3", "--store", str(tmp_path / "plain_store"))) == 0
    a, b = np.load(plain), np.load(finer)
    assert int(a["sets_level"]) == -1 and int(b["sets_level"]) == 3
    assert np.array_equal(a["safe"], b["safe"])  # P1 is the graph's
    k = min(a["reach"].shape[0], b["reach"].shape[0])
    assert (b["reach"][:k] <= a["reach"][:k]).all()  # each set within the graph's
