import json

import numpy as np
import pytest

from tests.learning._data import synthetic, write_h5
from verigan.cli.main import main
from verigan.networks import load_nnet
from verigan.networks.onnx import load_onnx
from verigan.observations.render import default_params_sha256


@pytest.fixture
def data_file(tmp_path):
    path = tmp_path / "data.h5"
    write_h5(path, synthetic(48, 0))
    return path


def _train(*args):
    return main(["train", *args, "--profile", "smoke", "--threads", "1"])


def test_controller_gan_distill_chain(tmp_path, data_file):
    assert _train("controller", "--data", str(data_file), "--out", str(tmp_path / "c")) == 0
    controller = load_nnet(tmp_path / "c" / "controller.nnet")
    assert controller.layer_sizes == (128, 8, 8, 8, 2)
    x = np.random.default_rng(0).uniform(0, 1, (4, 128))
    assert np.allclose(load_onnx(tmp_path / "c" / "controller.onnx").evaluate(x), controller.evaluate(x), atol=1e-4)
    record = json.loads((tmp_path / "c" / "record.json").read_text())
    assert record["seed"] == 0 and record["profile"] == "smoke" and record["data"]["n"] == 48
    assert record["data"]["renderer_params_sha256"] is None  # synthetic data, not renders: nothing to name
    assert record["command"].startswith("verigan train controller ") and "--profile smoke" in record["command"]
    assert set(record["files"]) == {"controller.nnet", "controller.onnx"}
    assert record["code_version"]

    assert _train("gan", "--data", str(data_file), "--out", str(tmp_path / "g"), "--seed", "3") == 0
    assert (tmp_path / "g" / "gan.pt").exists() and list((tmp_path / "g" / "samples").glob("*.png"))

    for mode in ("supervised", "adversarial"):
        out = tmp_path / mode
        args = [
            "distill",
            "--data",
            str(data_file),
            "--gan",
            str(tmp_path / "g"),
            "--out",
            str(out),
            "--mode",
            mode,
        ]
        assert _train(*args) == 0
        generator = load_nnet(out / f"generator_{mode}.nnet")
        assert generator.n_inputs == 4 and generator.n_outputs == 128
        assert json.loads((out / "record.json").read_text())["stage"] == f"distill-{mode}"
        assert _train(*args, "--resume") == 0  # finished run: resume does no more work
        assert np.array_equal(load_nnet(out / f"generator_{mode}.nnet").weights[0], generator.weights[0])


def test_missing_data_is_one_line_and_exit_2(tmp_path, capsys):
    assert _train("controller", "--data", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o")) == 2
    assert "none.h5: no such file" in capsys.readouterr().err


def test_resume_from_another_stage_is_refused(tmp_path, data_file, capsys):
    assert _train("controller", "--data", str(data_file), "--out", str(tmp_path / "o")) == 0
    assert _train("gan", "--data", str(data_file), "--out", str(tmp_path / "o"), "--resume") == 2
    assert "checkpoint is for 'controller'" in capsys.readouterr().err


def test_distill_needs_a_trained_gan(tmp_path, data_file, capsys):
    args = [
        "distill",
        "--data",
        str(data_file),
        "--gan",
        str(tmp_path / "nogan"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert _train(*args) == 2
    assert "no trained GAN" in capsys.readouterr().err


def test_help_and_profiles_do_not_load_torch():
    """`verigan train --help` and the profiles are torch-free (torch takes seconds to import); the training
    names still resolve on use. A fresh interpreter, since this one has torch loaded already."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from verigan.cli.main import main\n"
        "from verigan.learning import PROFILES\n"
        "assert main(['train', '--help']) == 0 and main(['train', 'gan', '--help']) == 0\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "from verigan.learning import distill, train_gan\n"
        "assert callable(distill) and callable(train_gan) and 'torch' in sys.modules\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_record_names_the_renderer_parameters_of_its_renders(tmp_path):
    data = tmp_path / "renders.h5"
    assert main(["dataset", "--n", "40", "--seed", "0", "--out", str(data)]) == 0
    assert _train("controller", "--data", str(data), "--out", str(tmp_path / "c")) == 0
    record = json.loads((tmp_path / "c" / "record.json").read_text())
    assert record["data"]["renderer_params_sha256"] == default_params_sha256()
