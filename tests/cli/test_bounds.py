"""`verigan bounds`: the npz layout, soundness on the cells, resume, and one-line errors."""

import numpy as np

from tests._cli import bounds_args
from tests._nets import random_network
from verigan.cli.main import main
from verigan.networks import save_nnet


def _net(tmp_path, rng, outputs=2):
    path = tmp_path / "full.nnet"
    save_nnet(random_network(rng, [4, 10, 10, outputs]), path)
    return path


def _run(path, out, *extra, workers=1):
    """``verigan bounds`` on a 4 x 3 grid, in one process unless told (the default, every core, is tested
    in tests/cli/test_workers.py; the results do not depend on it)."""
    return main(bounds_args(path, out, (4, 3), "--max-splits", "40", "--workers", str(workers), *extra))


def test_writes_sound_bounds_in_the_documented_layout(tmp_path, rng):
    path = _net(tmp_path, rng)
    out = tmp_path / "b.npz"
    assert _run(path, out, "--cells", "1:3,0:2") == 0
    with np.load(out) as d:
        assert d["p_edges"].shape == (5,) and d["theta_edges"].shape == (4,)
        lo, hi = d["phi_min"], d["phi_max"]
        assert lo.shape == hi.shape == d["converged"].shape == (4, 3)
        computed = np.isfinite(lo)
        assert computed[1:3, 0:2].all() and computed.sum() == 4
        p_edges, t_edges = d["p_edges"], d["theta_edges"]
    from verigan.networks import load_nnet

    net = load_nnet(path).then_affine([[-0.74, -0.44]])
    for i, j in zip(*np.nonzero(computed), strict=True):
        n = 4000
        x = np.stack(
            [
                rng.uniform(-0.8, 0.8, n),
                rng.uniform(-0.8, 0.8, n),
                rng.uniform(p_edges[i], p_edges[i + 1], n),
                rng.uniform(t_edges[j], t_edges[j + 1], n),
            ],
            axis=1,
        )
        phi = net.evaluate(x)[:, 0]
        assert lo[i, j] <= phi.min() and phi.max() <= hi[i, j]


def test_rerun_resumes_and_other_settings_are_refused(tmp_path, rng, capsys):
    path = _net(tmp_path, rng)
    out = tmp_path / "b.npz"
    assert _run(path, out, "--cells", "0:2,0:3") == 0
    with np.load(out) as d:
        first = d["phi_max"].copy()
    capsys.readouterr()
    assert _run(path, out) == 0
    assert "6 already in" in capsys.readouterr().err
    with np.load(out) as d:
        np.testing.assert_array_equal(d["phi_max"][:2], first[:2])
        assert np.isfinite(d["phi_max"]).all()
    whole = tmp_path / "whole.npz"  # one run, other chunks, its own store: the same bits
    assert _run(path, whole, "--chunk", "5") == 0
    with np.load(out) as a, np.load(whole) as b:
        for key in ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits_min", "n_splits_max"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert _run(path, out, "--tol", "0.01") == 2
    assert "different settings" in capsys.readouterr().err


def test_a_rerun_with_other_coefficients_or_a_file_from_an_older_hash_is_refused(tmp_path, rng, capsys):
    """The settings hash names the control network's weights: other --coeffs are other settings, and a file
    whose hash was made the old way (bounds version 7) is one line saying so, never silently resumed."""
    import json

    def refused(argv, fragment):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and err.startswith("verigan: error: ") and fragment in err.splitlines()[0], err

    path = _net(tmp_path, rng)
    out = tmp_path / "b.npz"
    same = ("--max-splits", "40", "--workers", "1")
    assert _run(path, out, "--cells", "0:1,0:1") == 0
    capsys.readouterr()
    assert _run(path, out, "--cells", "0:1,0:2") == 0
    assert "1 already in" in capsys.readouterr().err
    refused(bounds_args(path, out, (4, 3), *same, "--coeffs", "-0.5", "-0.9"), "different settings")
    with np.load(out) as d:
        arrays = dict(d)
    settings = json.loads(str(arrays["settings"]))
    arrays["settings"] = np.array(json.dumps({**settings, "bounds_version": 7}))
    arrays["settings_hash"] = np.array("0" * 64)
    np.savez(out, **arrays)
    refused(bounds_args(path, out, (4, 3), *same), "older verigan (bounds version 7)")


def test_bad_input_is_one_line(tmp_path, rng, capsys):
    path = _net(tmp_path, rng, outputs=3)
    assert _run(path, tmp_path / "b.npz") == 2
    err = capsys.readouterr().err
    assert "3 outputs" in err and "Traceback" not in err
    assert _run(_net(tmp_path, rng), tmp_path / "c.npz", "--cells", "0:9,0:1") == 2
    assert "--cells" in capsys.readouterr().err


def test_bad_options_name_the_option_and_out_folders_are_created(tmp_path, rng, capsys):
    """Each bad option is refused on its own line, before any work; --out's folder is created."""
    path = _net(tmp_path, rng)
    cases = [
        (("--latent-bound", "inf"), "--latent-bound inf: must be finite"),
        (("--latent-bound", "0"), "--latent-bound 0: must be positive"),
        (("--tol", "inf"), "--tol inf: must be finite"),
        (("--tol", "0"), "--tol 0: must be positive"),
        (("--p-range", "-inf", "1"), "--p-range -inf 1: must be finite"),
        (("--theta-range", "1", "1"), "--theta-range 1 1: must be increasing"),
        (("--coeffs", "nan", "1"), "--coeffs nan 1: must be finite"),
        (("--max-splits", "-1"), "--max-splits -1: must be at least 0"),
        (("--batch-size", "1"), "--batch-size 1: must be at least 2"),
        (("--grid", "0", "3"), "--grid 0 3: must be positive"),
        (("--grid", "100000000", "3"), "--grid 100000000 3: must be positive and at most 4096 a side"),
    ]
    for extra, message in cases:
        assert _run(path, tmp_path / "x.npz", *extra) == 2, extra
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "x.npz").exists()
    assert _run(path, tmp_path, "--max-splits", "1") == 2
    assert "is a folder" in capsys.readouterr().err
    assert _run(path, tmp_path / "new" / "deeper" / "b.npz", "--max-splits", "2") == 0
    assert (tmp_path / "new" / "deeper" / "b.npz").is_file()


def test_workers_give_the_results_of_one_process(tmp_path, rng):
    path = _net(tmp_path, rng)
    one, two = tmp_path / "one.npz", tmp_path / "two.npz"
    assert _run(path, one, "--chunk", "5") == 0
    assert _run(path, two, "--chunk", "5", workers=2) == 0
    with np.load(one) as a, np.load(two) as b:
        assert str(a["settings"]) == str(b["settings"])  # the worker count is not a setting: results agree
        for key in ("phi_min", "phi_max", "gap_min", "gap_max", "n_splits_min", "n_splits_max"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # the same chunks: bit for bit
        assert np.isfinite(b["phi_min"]).all()


def test_every_search_option_is_checked_once_and_named(tmp_path, rng, capsys):
    """The search options are one `Search`, checked by its own rules: each bad value is one line naming the
    option, in `verigan bounds` and `verigan reach` alike; `verigan run` names the setting."""
    from tests._cli import one_line_error
    from tests.pipeline._fixtures import write_problem

    path = _net(tmp_path, rng)
    for flags, message in (
        (("--splits-per-round", "0"), "--splits-per-round 0: must be at least 1"),
        (("--alpha-steps", "-2"), "--alpha-steps -2: must be at least 0"),
        (("--max-active", "0"), "--max-active 0: must be at least 1"),
    ):
        one_line_error(capsys, bounds_args(path, tmp_path / "x.npz", (4, 3), *flags), message)
        args = ["reach", "--network", str(path), "--grid", "4", "3", "--out", str(tmp_path / "r.npz"), *flags]
        one_line_error(capsys, args, message)
    problem = write_problem(tmp_path / "p")
    args = ["run", str(problem), "--out", str(tmp_path / "o"), "--batch-size", "1"]
    one_line_error(capsys, args, "settings.batch_size = 1 is out of range")
    assert not (tmp_path / "x.npz").exists()
