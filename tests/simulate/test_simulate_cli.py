"""``verigan simulate`` through the CLI: npz contents, figures and errors."""

from __future__ import annotations

import numpy as np

from tests._cli import one_line_error
from tests._nets import random_network
from verigan.cli.main import main
from verigan.networks import save_nnet


def _nets(tmp_path, rng):
    controller = random_network(rng, (128, 6, 2), scale=0.2)
    generator = random_network(rng, (4, 8, 128), scale=0.3)
    save_nnet(controller, tmp_path / "c.nnet")
    save_nnet(generator, tmp_path / "g.nnet")
    return tmp_path / "c.nnet", tmp_path / "g.nnet"


def test_simulate_writes_both_runs_and_figures(tmp_path, rng):
    c, g = _nets(tmp_path, rng)
    out = tmp_path / "traj.npz"
    common = ["simulate", "--controller", str(c), "--generator", str(g), "--starts", "3", "--duration", "3"]
    assert main([*common, "--p-range", "-4", "4", "--out", str(out)]) == 0
    r = np.load(out)
    np.testing.assert_allclose(r["p0"], [-4, 0, 4])
    for run in ("rendered", "generated"):
        assert r[f"{run}_p"].shape == (3, 61) and r[f"{run}_p_hat"].shape == (3, 3)
        np.testing.assert_allclose(r[f"{run}_p"][:, 0], [-4, 0, 4])
        np.testing.assert_allclose(r[f"{run}_phi"], -0.74 * r[f"{run}_p_hat"] - 0.44 * r[f"{run}_theta_hat"])
    for suffix in ("trajectories", "predictions"):
        assert (tmp_path / f"traj_{suffix}.png").stat().st_size > 0
    # seeded: the same command gives the same trajectories
    again = tmp_path / "again.npz"
    assert main([*common, "--p-range", "-4", "4", "--out", str(again), "--no-figures"]) == 0
    np.testing.assert_array_equal(np.load(again)["generated_p"], r["generated_p"])
    np.testing.assert_array_equal(np.load(again)["rendered_p"], r["rendered_p"])


def test_simulate_errors(tmp_path, rng, capsys):
    c, g = _nets(tmp_path, rng)
    out = str(tmp_path / "o.npz")
    assert main(["simulate", "--controller", str(g), "--generator", str(g), "--out", out]) == 2
    assert "128 -> 2" in capsys.readouterr().err
    assert main(["simulate", "--controller", str(c), "--generator", str(c), "--out", out]) == 2
    assert "(z1, z2, p, θ)" in capsys.readouterr().err
    assert main(["simulate", "--controller", str(c), "--generator", str(g), "--out", str(tmp_path / "o.csv")]) == 2
    assert "npz" in capsys.readouterr().err


def _one_line_error(capsys, args, *fragments):
    one_line_error(capsys, ["simulate", *args], *fragments)


def test_simulate_refuses_non_finite_options_starts_off_the_generator_and_unwritable_out(tmp_path, rng, capsys):
    c, g = _nets(tmp_path, rng)
    base = ["--controller", str(c), "--generator", str(g), "--out", str(tmp_path / "s.npz"), "--no-figures"]
    _one_line_error(capsys, [*base, "--duration", "inf"], "--duration inf: must be finite")
    _one_line_error(capsys, [*base, "--duration", "nan"], "--duration nan: must be finite")
    _one_line_error(capsys, [*base, "--latent-bound", "inf"], "--latent-bound inf: must be finite")
    _one_line_error(capsys, [*base, "--p-range", "nan", "1"], "--p-range nan 1: must be finite")
    _one_line_error(capsys, [*base, "--image-scale", "nan"], "--image-scale nan")
    assert main(["simulate", *base, "--seed", "-1"]) == 2
    assert "Invalid value for '--seed'" in capsys.readouterr().err
    bounded = random_network(rng, (4, 8, 128), scale=0.3).with_domain([-1, -1, -11, -30], [1, 1, 11, 30])
    save_nnet(bounded, tmp_path / "bounded.nnet")
    args = [*base, "--generator", str(tmp_path / "bounded.nnet"), "--p-range", "100", "200"]
    _one_line_error(capsys, args, "--p-range 100 200 --theta0 0: starts outside the domain", "bounded.nnet")
    (tmp_path / "taken.npz").mkdir()
    _one_line_error(capsys, [*base, "--out", str(tmp_path / "taken.npz")], "taken.npz: cannot write")
    assert not (tmp_path / "s.npz").exists()
