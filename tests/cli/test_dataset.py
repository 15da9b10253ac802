"""``verigan dataset`` and ``verigan render`` through the CLI entry point."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

import numpy as np

from verigan.cli.main import main
from verigan.observations import datasets, render


def test_dataset_writes_the_paper_sampling(tmp_path, capsys):
    out = tmp_path / "d.h5"
    assert main(["dataset", "--n", "6", "--seed", "0", "--out", str(out)]) == 0
    states, images = datasets.read_h5(out)
    assert states.shape == (6, 3) and images.shape == (6, 8, 16)
    assert np.all(np.abs(states[:, 0]) <= 11) and np.all(np.abs(states[:, 1]) <= 30)
    assert np.all((states[:, 2] >= 322) & (states[:, 2] <= 522))
    assert "wrote" in capsys.readouterr().out
    again = tmp_path / "again.h5"
    assert main(["dataset", "--n", "6", "--seed", "0", "--out", str(again)]) == 0
    np.testing.assert_array_equal(datasets.read_h5(again)[1], images)


def test_dataset_names_the_renderer_parameters(tmp_path):
    out, own = tmp_path / "d.h5", tmp_path / "own.h5"
    assert main(["dataset", "--n", "2", "--seed", "0", "--out", str(out)]) == 0
    assert datasets.read_renderer_sha256(out) == render.default_params_sha256()
    params = tmp_path / "p.json"
    params.write_text(json.dumps({**asdict(render.default_params()), "asphalt": 131.0}))
    assert main(["dataset", "--n", "2", "--seed", "0", "--params", str(params), "--out", str(own)]) == 0
    assert datasets.read_renderer_sha256(own) == hashlib.sha256(params.read_bytes()).hexdigest()
    assert datasets.read_renderer_sha256(own) != render.default_params_sha256()


def test_dataset_downtrack_option(tmp_path):
    out = tmp_path / "d.h5"
    assert main(["dataset", "--n", "4", "--seed", "1", "--downtrack", "50", "90", "--out", str(out)]) == 0
    states, _ = datasets.read_h5(out)
    assert np.all((states[:, 2] >= 50) & (states[:, 2] <= 90))


def test_dataset_bad_params_file(tmp_path, capsys):
    (tmp_path / "p.json").write_text('{"camera": 1}')
    code = main(["dataset", "--n", "2", "--params", str(tmp_path / "p.json"), "--out", str(tmp_path / "d.h5")])
    assert code == 2
    assert "p.json: unknown renderer parameter" in capsys.readouterr().err


def test_render_from_csv(tmp_path):
    (tmp_path / "s.csv").write_text("p,theta,downtrack\n0,0,400\n-3,10,350\n")
    out = tmp_path / "o.npy"
    assert main(["render", "--states", str(tmp_path / "s.csv"), "--out", str(out), "--seed", "2"]) == 0
    images = np.load(out)
    assert images.shape == (2, 8, 16) and images.dtype == np.float32
    np.testing.assert_array_equal(images, render.render(np.array([[0, 0, 400], [-3, 10, 350.0]]), seed=2))


def test_render_bad_csv(tmp_path, capsys):
    (tmp_path / "s.csv").write_text("p,heading\n0,0\n")
    assert main(["render", "--states", str(tmp_path / "s.csv"), "--out", str(tmp_path / "o.npy")]) == 2
    err = capsys.readouterr().err
    assert "s.csv: missing column(s) theta, downtrack" in err
    assert main(["render", "--states", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o.npy")]) == 2
    assert "none.csv: no such file" in capsys.readouterr().err


def test_render_and_dataset_refuse_negative_seeds_and_unwritable_out(tmp_path, capsys):
    (tmp_path / "s.csv").write_text("p,theta,downtrack\n0,0,400\n")
    base = ["render", "--states", str(tmp_path / "s.csv")]
    assert main([*base, "--out", str(tmp_path / "o.npy"), "--seed", "-1"]) == 2
    assert "Invalid value for '--seed'" in capsys.readouterr().err
    assert main(["dataset", "--n", "2", "--seed", "-1", "--out", str(tmp_path / "d.h5")]) == 2
    assert "Invalid value for '--seed'" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "absent" / "o.npy")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("verigan: error: --out ") and "o.npy: cannot write" in err and len(err.splitlines()) == 1
    assert main([*base, "--out", str(tmp_path / "o.images")]) == 0  # exactly that name, no .npy added
    assert np.load(tmp_path / "o.images").shape == (1, 8, 16)
