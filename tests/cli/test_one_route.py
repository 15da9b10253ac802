"""One route from network to report: `verigan bounds` then `verigan reach` give exactly what `verigan run` gives
on the same problem (the embedded default, on a small grid)."""

from __future__ import annotations

import numpy as np
import pytest

from verigan.cli.main import main


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_bounds_then_reach_give_what_run_gives_on_the_embedded_default(tmp_path, capsys):
    grid, search = ["--grid", "6", "5"], ["--tol", "0.05", "--max-splits", "30"]
    run = tmp_path / "run"
    options = ["--recall-images", "0", "--no-simulate", "--workers", "1", "--method", "paper"]
    assert main(["run", *grid, *search, *options, "--out", str(run)]) == 0
    bounds, reach = tmp_path / "b.npz", tmp_path / "r.npz"
    networks = ["--generator", "embedded:supervised", "--controller", "embedded:controller"]
    assert main(["bounds", *networks, *grid, *search, "--workers", "1", "--out", str(bounds)]) == 0
    assert main(["reach", "--bounds", str(bounds), "--out", str(reach), "--no-figures"]) == 0
    capsys.readouterr()
    for ours, theirs in ((bounds, run / "bounds.npz"), (reach, run / "reach.npz")):
        with np.load(ours) as a, np.load(theirs) as b:
            shared = (set(a.files) & set(b.files)) - {"settings", "settings_hash"}
            assert {"phi_min", "safe", "reach"} & shared
            for key in sorted(shared):
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    with np.load(reach) as r:
        assert r["reach"][0].any() and r["reach"].shape[1:] == (6, 5) and r["off_runway"].any()


def test_every_network_option_takes_embedded_names(tmp_path, capsys):
    """``embedded:NAME`` goes wherever a network file goes (here: net info, net convert, net compose, and a
    wrong name is one error line)."""
    from tests._cli import one_line_error

    assert main(["net", "info", "embedded:controller"]) == 0
    assert "128" in capsys.readouterr().out
    assert main(["net", "convert", "embedded:supervised", str(tmp_path / "g.onnx")]) == 0
    composed = tmp_path / "full.nnet"
    args = ["net", "compose", "--generator", "embedded:supervised", "--controller", "embedded:controller"]
    assert main([*args, "--image-scale", "0.5", "--image-shift", "0.5", "--out", str(composed)]) == 0
    capsys.readouterr()
    one_line_error(capsys, ["net", "info", "embedded:nosuch"], "embedded:nosuch: no such embedded network")


def test_reach_from_a_network_finds_every_cell_that_bounds_stored(tmp_path, rng, capsys):
    """`verigan bounds` and `verigan reach --network` compute the table by one stage over one store: with the
    same --store, reach finds every cell and gives the same table, bit for bit."""
    from tests._cli import bounds_args
    from tests._nets import random_network
    from verigan.networks import save_nnet

    net, store = tmp_path / "full.nnet", tmp_path / "store"
    save_nnet(random_network(rng, [4, 10, 10, 2]), net)
    same = ["--max-splits", "40", "--workers", "1", "--store", str(store)]
    bounds, reach = tmp_path / "b.npz", tmp_path / "r.npz"
    assert main(bounds_args(net, bounds, (4, 3), *same, "--chunk", "5")) == 0
    capsys.readouterr()
    box = ["--grid", "4", "3", "--p-range", "-2", "2", "--theta-range", "-3", "3", "--init-p", "-1", "1"]
    argv = ["reach", "--network", str(net), *box, *same, "--method", "paper", "--no-figures", "--out", str(reach)]
    assert main(argv) == 0
    assert "12 cells: 12 stored" in capsys.readouterr().err
    with np.load(bounds) as a, np.load(reach) as b:
        for key in ("phi_min", "phi_max"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
