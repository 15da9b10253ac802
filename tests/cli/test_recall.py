"""``verigan recall`` through the CLI: npz contents, figures, conventions, X-Plane folders and errors."""

from __future__ import annotations

import numpy as np

from tests._cli import one_line_error
from tests._nets import random_network
from tests._shared import published, xplane_dir
from verigan.cli.main import main
from verigan.networks import save_nnet
from verigan.observations.datasets import write_h5

PUBLISHED_FLAGS = [
    "--nnet-normalization",
    "ignore",
    "--input-scale",
    "1",
    "1",
    "6.366468343804353",
    "17.248858791583547",
]


def _data(tmp_path, rng, n=5):
    states = np.c_[rng.uniform(-5, 5, n), rng.uniform(-10, 10, n), rng.uniform(0, 100, n)]
    images = rng.uniform(0, 1, (n, 8, 16))
    path = tmp_path / "data.h5"
    write_h5(path, states, images)
    return path, states, images.astype(np.float32).astype(np.float64)


def _generator(tmp_path, rng, name="g.nnet", scale=0.3):
    net = random_network(rng, (4, 10, 128), scale=scale)
    save_nnet(net, tmp_path / name)
    return tmp_path / name, net


def test_recall_writes_brackets_sampling_and_figures(tmp_path, rng):
    data, states, images = _data(tmp_path, rng)
    g, net = _generator(tmp_path, rng)
    g2, _ = _generator(tmp_path, rng, "g2.nnet")
    out = tmp_path / "radii.npz"
    code = main(
        [
            "recall",
            "--generator",
            str(g),
            "--compare",
            str(g2),
            "--data",
            str(data),
            "--out",
            str(out),
            "--max-images",
            "4",
            "--samples",
            "64",
            "--max-splits",
            "200",
        ]
    )
    assert code == 0
    r = np.load(out)
    assert r["lower"].shape == r["upper"].shape == (4,) and r["z_best"].shape == (4, 2)
    assert np.all(r["lower"] <= r["upper"]) and np.all(r["lower"] <= r["sampled"])
    np.testing.assert_array_equal(r["converged"], r["upper"] - r["lower"] <= float(r["tol"]))
    assert r["compare_upper"].shape == (4,) and float(r["latent_bound"]) == 0.8
    # distances are in the [0, 1] convention: image = 0.5 g + 0.5
    generated = 0.5 * net.evaluate(np.c_[r["z_best"], states[:4, :2]]) + 0.5
    attained = np.sqrt(((generated - images[:4].reshape(4, -1)) ** 2).sum(axis=1))
    assert np.all(attained <= r["upper"])
    for suffix in ("hist", "recall", "pairs", "pairs_compare"):
        assert (tmp_path / f"radii_{suffix}.png").stat().st_size > 0


def test_recall_image_convention_options(tmp_path, rng):
    data, states, images = _data(tmp_path, rng, n=2)
    g, net = _generator(tmp_path, rng)
    out = tmp_path / "r.npz"
    args = [
        "recall",
        "--generator",
        str(g),
        "--data",
        str(data),
        "--out",
        str(out),
        "--no-figures",
        "--samples",
        "16",
    ]
    assert main([*args, "--image-scale", "1", "--image-shift", "0"]) == 0
    r = np.load(out)
    attained = np.sqrt(((net.evaluate(np.c_[r["z_best"], states[:, :2]]) - images.reshape(2, -1)) ** 2).sum(axis=1))
    assert np.all(attained <= r["upper"])
    assert not (tmp_path / "r_hist.png").exists()


def test_recall_on_xplane_images_with_the_published_generator(tmp_path):
    g = published("supervised_mlp.nnet")
    folder = xplane_dir()
    out = tmp_path / "x.npz"
    args = [
        "recall",
        "--generator",
        str(g),
        *PUBLISHED_FLAGS,
        "--data",
        str(folder),
        "--out",
        str(out),
        "--max-images",
        "2",
        "--max-splits",
        "10",
        "--samples",
        "64",
        "--no-figures",
    ]
    assert main(args) == 0
    r = np.load(out)
    assert np.all(r["lower"] <= r["upper"]) and np.all(r["lower"] <= r["sampled"])
    np.testing.assert_array_equal(r["converged"], r["upper"] - r["lower"] <= float(r["tol"]))
    assert np.all(r["upper"] > 0.1)  # real images are not generated exactly


def test_recall_errors(tmp_path, rng, capsys):
    data, _, _ = _data(tmp_path, rng, n=2)
    bad = random_network(rng, (4, 6, 10))
    save_nnet(bad, tmp_path / "bad.nnet")
    assert (
        main(
            [
                "recall",
                "--generator",
                str(tmp_path / "bad.nnet"),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "o.npz"),
            ]
        )
        == 2
    )
    assert "bad.nnet" in capsys.readouterr().err
    g, _ = _generator(tmp_path, rng)
    assert (
        main(
            [
                "recall",
                "--generator",
                str(g),
                "--data",
                str(tmp_path / "none.h5"),
                "--out",
                str(tmp_path / "o.npz"),
            ]
        )
        == 2
    )
    assert "none.h5" in capsys.readouterr().err
    assert main(["recall", "--generator", str(g), "--data", str(data), "--out", str(tmp_path / "o.txt")]) == 2
    assert "npz" in capsys.readouterr().err


def _one_line_error(capsys, args, *fragments):
    one_line_error(capsys, ["recall", *args], *fragments)


def test_recall_refuses_empty_or_out_of_range_data_and_bad_options(tmp_path, rng, capsys):
    g, _ = _generator(tmp_path, rng)
    base = ["--generator", str(g), "--out", str(tmp_path / "o.npz"), "--no-figures", "--samples", "16"]
    write_h5(tmp_path / "empty.h5", np.zeros((0, 3)), np.zeros((0, 8, 16)))
    _one_line_error(capsys, [*base, "--data", str(tmp_path / "empty.h5")], "empty.h5: no images")
    write_h5(tmp_path / "bytes.h5", np.zeros((2, 3)), np.full((2, 8, 16), 200.0))
    _one_line_error(capsys, [*base, "--data", str(tmp_path / "bytes.h5")], "bytes.h5: image values span")
    data, _, _ = _data(tmp_path, rng, n=2)
    _one_line_error(capsys, [*base, "--data", str(data), "--image-scale", "nan"], "--image-scale nan")
    _one_line_error(
        capsys, [*base, "--data", str(data), "--compare", "embedded:nope"], "--compare embedded:nope: no such"
    )
    (tmp_path / "taken.npz").mkdir()
    args = [*base, "--data", str(data), "--max-splits", "2", "--out", str(tmp_path / "taken.npz")]
    _one_line_error(capsys, args, "taken.npz: cannot write")
    assert not (tmp_path / "o.npz").exists()


def test_recall_refuses_states_outside_the_generator_domain(tmp_path, rng, capsys):
    net = random_network(rng, (4, 10, 128), scale=0.3).with_domain([-1, -1, -11, -30], [1, 1, 11, 30])
    save_nnet(net, tmp_path / "g.nnet")
    states = np.array([[0.0, 0.0, 0.0], [500.0, 0.0, 0.0]])
    write_h5(tmp_path / "far.h5", states, rng.uniform(0, 1, (2, 8, 16)))
    args = ["--generator", str(tmp_path / "g.nnet"), "--data", str(tmp_path / "far.h5")]
    _one_line_error(
        capsys, [*args, "--out", str(tmp_path / "o.npz")], "far.h5: image 1 has p = 500, outside the domain [-11, 11]"
    )
