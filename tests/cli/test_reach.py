"""``verigan reach``: results file, figures, headline numbers, and one-line errors with exit code 2."""

from __future__ import annotations

import numpy as np
import pytest

from tests._cli import one_line_error
from tests.reach._tables import grid, linear_table, write_bounds
from verigan.cli.main import main
from verigan.reach import p1, p2
from verigan.reach.successors import from_table


@pytest.fixture
def bounds(tmp_path):
    g = grid(p=(-11, 11, 32), theta=(-30, 30, 32))
    t = linear_table(g, widen=1.0)
    return write_bounds(tmp_path / "bounds.npz", g, t.phi_min.reshape(g.shape), t.phi_max.reshape(g.shape)), t


def test_reach_writes_results_and_figures(tmp_path, bounds, capsys):
    path, table = bounds
    out = tmp_path / "res" / "reach.npz"
    code = main(
        [
            "reach",
            "--bounds",
            str(path),
            "--init-p",
            "-5",
            "5",
            "--init-theta",
            "-10",
            "10",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    with np.load(out) as d:
        safe, reach, step = d["safe"], d["reach"], int(d["converged_step"])
        assert str(d["grid_exit"]) == "clamp" and d["init_p"].tolist() == [-5.0, 5.0]
    graph = from_table(table)
    r1 = p1.solve(graph, table.partition.off_runway())
    r2 = p2.solve(graph, p2.initial_set(table.partition, [-5.0, -10.0], [5.0, 10.0]), max_steps=50)
    np.testing.assert_array_equal(safe, r1.safe.reshape(32, 32))
    np.testing.assert_array_equal(reach, r2.reach.reshape(-1, 32, 32))
    assert step == r2.converged_step >= 0 and reach.shape[0] == step + 2
    on = ~r1.off_runway
    assert f"{int(r1.safe.sum())} of {int(on.sum())} on-runway cells certified safe" in text
    assert f"converged at step {step}" in text
    for name in ("safe", "p2"):
        for ext in ("png", "pdf"):
            assert (out.parent / f"reach_{name}.{ext}").stat().st_size > 1000


def test_reach_grid_exit_and_max_steps(tmp_path, bounds, capsys):
    path, _ = bounds
    out = tmp_path / "r.npz"
    assert (
        main(
            [
                "reach",
                "--bounds",
                str(path),
                "--out",
                str(out),
                "--grid-exit",
                "fail",
                "--max-steps",
                "2",
                "--no-figures",
            ]
        )
        == 0
    )
    with np.load(out) as d:
        assert str(d["grid_exit"]) == "fail" and d["reach"].shape[0] == 3 and int(d["converged_step"]) == -1
    assert "not converged within 2 steps" in capsys.readouterr().out
    assert not (tmp_path / "r_safe.png").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (dict(phi_min=None), "missing key(s) phi_min"),
        (dict(phi_min=np.zeros((3, 3))), "phi_min has shape (3, 3), expected (4, 4)"),
        (dict(p_edges=np.array([-11.0, -5.0, -6.0, 5.0, 11.0])), "p_edges is not strictly increasing"),
        (dict(phi_min=np.full((4, 4), 2.0)), "phi_min > phi_max in cell [0, 0]"),
    ],
)
def test_reach_bad_bounds_file(tmp_path, capsys, extra, message):
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 4))
    path = write_bounds(tmp_path / "b.npz", g, -1.0, 1.0, **extra)
    assert main(["reach", "--bounds", str(path), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("verigan: error: ") and str(path) in err and message in err
    assert len(err.strip().splitlines()) <= 2 and not (tmp_path / "r.npz").exists()


def test_reach_reports_unknown_cells(tmp_path, capsys):
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    t = linear_table(g, widen=1.0)
    lo = t.phi_min.reshape(g.shape).copy()
    lo[8, 8] = np.nan
    path = write_bounds(tmp_path / "b.npz", g, lo, t.phi_max.reshape(g.shape))
    out = tmp_path / "r.npz"
    assert main(["reach", "--bounds", str(path), "--out", str(out), "--no-figures"]) == 0
    assert "note: 1 cells have no control bounds (NaN)" in capsys.readouterr().out
    with np.load(out) as d:
        assert not d["safe"][8, 8] and d["failing"][8, 8]


def test_reach_refusals(tmp_path, bounds, capsys):
    path, _ = bounds
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"garbage")
    cases = [
        (
            ["--bounds", str(tmp_path / "none.npz"), "--out", str(tmp_path / "r.npz")],
            "none.npz: no such file",
        ),
        (["--bounds", str(corrupt), "--out", str(tmp_path / "r.npz")], "not a readable .npz"),
        (["--bounds", str(path), "--out", str(tmp_path / "r.txt")], "expected a .npz path"),
        (["--bounds", str(path), "--out", str(path)], "would overwrite --bounds"),
        (
            ["--bounds", str(path), "--out", str(tmp_path / "r.npz"), "--refine", "1"],
            "--refine needs --network",
        ),
        (
            [
                "--bounds",
                str(path),
                "--out",
                str(tmp_path / "r.npz"),
                "--grid-exit",
                "fail",
                "--init-p",
                "-12",
                "0",
            ],
            "reaches past the grid",
        ),
    ]
    for args, message in cases:
        assert main(["reach", *args]) == 2, args
        assert message in capsys.readouterr().err, args


def test_reach_makes_cells_turning_past_ninety_degrees_unknown(tmp_path, capsys):
    """As `verigan run` does (`verigan.reach.analysis.usable`): a cell whose corner headings turn past |θ| = 90°
    within a step has no sound successor box, so it is unknown (failing), not a reason to stop."""
    from verigan.reach.analysis import usable
    from verigan.reach.cells import load_bounds

    g = grid(p=(-11, 11, 4), theta=(-80, 80, 4))
    path = write_bounds(tmp_path / "b.npz", g, -1.0, 30.0)
    out = tmp_path / "r.npz"
    assert main(["reach", "--bounds", str(path), "--out", str(out), "--no-figures"]) == 0
    assert "4 cells have bounds the corner rule cannot use" in capsys.readouterr().out
    unusable = usable(load_bounds(path).table)[1].reshape(g.shape)
    assert unusable[:, 3].all() and not unusable[:, :3].any()  # θ up to 80° + 33° of turn: past 90°
    with np.load(out) as d:
        assert not d["safe"][unusable].any()


def test_reach_refine_with_a_stand_in_verifier(tmp_path, monkeypatch, capsys):
    import sys
    from types import ModuleType

    from tests.reach._tables import affine_network, corner_bounds, verified_table
    from verigan.networks.nnet import save_nnet
    from verigan.report import reach_figures

    fake = ModuleType("verigan.optimize")
    fake.control_bounds = corner_bounds
    monkeypatch.setitem(sys.modules, "verigan.optimize", fake)
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    net = affine_network(latent_weight=2.0)
    t = verified_table(g, net)
    path = write_bounds(tmp_path / "b.npz", g, t.phi_min.reshape(g.shape), t.phi_max.reshape(g.shape))
    two = net.then_affine(np.array([[1.0], [0.0]]))  # two outputs (φ, 0): with --coeffs 1 0 the same steering
    save_nnet(two, tmp_path / "full.nnet")
    out = tmp_path / "r.npz"
    args = [
        "reach",
        "--bounds",
        str(path),
        "--out",
        str(out),
        "--refine",
        "2",
        "--network",
        str(tmp_path / "full.nnet"),
    ]
    args += ["--nnet-normalization", "ignore", "--coeffs", "1", "0", "--no-figures"]
    assert main(args) == 0
    text = capsys.readouterr().out
    with np.load(out) as d:
        shares = d["refine_safe_share"]
        assert shares.shape == (3,) and shares[2] > shares[1] > shares[0]
        assert d["refine_seconds"].shape == (2,) and d["refined_lower"].shape == (d["refine_cells"][-1], 2)
        assert d["safe"].shape == (16, 16)  # the base-grid map is kept
        np.testing.assert_array_equal(d["refine_verified"], np.diff(d["refine_cells"]) * 4 // 3)
        fig = reach_figures.refined_safe_map(
            d["refined_lower"], d["refined_upper"], d["refined_safe"], d["refined_off_runway"]
        )
        assert len(fig.axes[0].collections[0].get_paths()) == d["refined_lower"].shape[0]
    assert "refine 1    split" in text and "points per second" in text
    # a network with the wrong shape is refused
    save_nnet(affine_network().then_affine(np.ones((3, 1))), tmp_path / "three.nnet")
    args[args.index(str(tmp_path / "full.nnet"))] = str(tmp_path / "three.nnet")
    assert main(args) == 2
    assert "has 3 outputs, expected 2" in capsys.readouterr().err


def _one_line_error(capsys, args, *fragments):
    one_line_error(capsys, ["reach", *args], *fragments)


def test_reach_refuses_non_finite_options_and_a_region_off_the_grid(tmp_path, bounds, capsys):
    path, _ = bounds
    base = ["--bounds", str(path), "--out", str(tmp_path / "r.npz"), "--no-figures"]
    _one_line_error(capsys, [*base, "--margin", "nan"], "--margin nan: must be finite")
    _one_line_error(capsys, [*base, "--margin", "inf"], "--margin inf: must be finite")
    _one_line_error(capsys, [*base, "--coeffs", "nan", "1"], "--coeffs nan 1: must be finite")
    _one_line_error(capsys, [*base, "--latent-bound", "inf"], "--latent-bound inf: must be finite")
    _one_line_error(capsys, [*base, "--init-p", "nan", "1"], "--init-p and --init-theta must be numbers")
    _one_line_error(
        capsys, [*base, "--init-p", "100", "200"], "--init-p 100 200", "the initial region lies outside the grid"
    )
    assert not (tmp_path / "r.npz").exists()


def test_reach_makes_cells_whose_bounds_cannot_drive_the_dynamics_unknown(tmp_path, capsys):
    """Bounds beyond |φ| = 90° say nothing the corner rule can use: every such cell is unknown (failing in P1),
    as in `verigan run`."""
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 4))
    path = write_bounds(tmp_path / "huge.npz", g, -1e308, 1e308)
    out = tmp_path / "r.npz"
    assert main(["reach", "--bounds", str(path), "--out", str(out), "--no-figures"]) == 0
    assert "16 cells have bounds the corner rule cannot use" in capsys.readouterr().out
    with np.load(out) as d:
        assert not d["safe"].any() and d["failing"].all()


def test_reach_unwritable_out_is_one_line(tmp_path, bounds, capsys):
    path, _ = bounds
    (tmp_path / "taken.npz").mkdir()
    _one_line_error(
        capsys, ["--bounds", str(path), "--out", str(tmp_path / "taken.npz"), "--no-figures"], "cannot write"
    )


def test_reach_refine_passes_every_search_setting(tmp_path, monkeypatch):
    """``--refine`` hands the verifier the whole search: every option given, none back at its default (it used
    to forward tol and max_splits only, so branching and alpha_steps silently fell back)."""
    import verigan.optimize
    from tests.reach._tables import affine_network, corner_bounds, verified_table
    from verigan.networks.nnet import save_nnet
    from verigan.optimize import Search

    seen = []

    def spy(network, lower, upper, search=None, **kwargs):
        seen.append(search)
        return corner_bounds(network, lower, upper, **kwargs)

    monkeypatch.setattr(verigan.optimize, "control_bounds", spy)
    g = grid(p=(-11, 11, 8), theta=(-30, 30, 8))
    net = affine_network(latent_weight=2.0)
    t = verified_table(g, net)
    path = write_bounds(tmp_path / "b.npz", g, t.phi_min.reshape(g.shape), t.phi_max.reshape(g.shape))
    save_nnet(net.then_affine(np.array([[1.0], [0.0]])), tmp_path / "full.nnet")
    settings = ["--tol", "0.5", "--max-splits", "7", "--branching", "widest", "--alpha-steps", "0"]
    settings += ["--batch-size", "16", "--max-active", "3", "--splits-per-round", "2"]
    args = ["reach", "--bounds", str(path), "--out", str(tmp_path / "r.npz"), "--refine", "1"]
    args += ["--network", str(tmp_path / "full.nnet"), "--coeffs", "1", "0", "--no-figures", *settings]
    assert main(args) == 0
    want = Search(tol=0.5, max_splits=7, branching="widest", alpha_steps=0, batch_size=16, max_active=3,
                  splits_per_round=2)  # fmt: skip
    assert seen and all(s == want for s in seen), seen
