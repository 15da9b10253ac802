"""`pip install verigan` without PyTorch: verification works; `verigan train` and `.pt` files say how to get it.

Each check runs in a fresh interpreter whose import system refuses ``torch`` (a meta-path finder that raises
the error Python raises for a missing package), as on a machine where the ``verigan[train]`` extra is not
installed.
"""

import pkgutil
import subprocess
import sys

import numpy as np

import verigan
from tests._cli import bounds_args
from tests._nets import random_network
from verigan.networks import save_nnet

BLOCK = """
import sys
class _Missing:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {missing!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, _Missing())
"""
NO_TORCH = BLOCK.format(missing=("torch",))
CLI = NO_TORCH + "from verigan.cli.main import main\nsys.exit(main(sys.argv[1:]))\n"
HINT = "needs PyTorch: pip install 'verigan[train]'"
# Training is torch by design; everything else must import without it.
TORCH_MODULES = {f"verigan.learning.{m}" for m in ("_training", "cgan", "controller", "distillation")}


def _verigan(*argv, cwd=None):
    return subprocess.run([sys.executable, "-c", CLI, *map(str, argv)], capture_output=True, text=True, cwd=cwd)


def test_every_module_but_training_imports_without_torch():
    """Nor onnxruntime at import time (`verigan verify` imports it where it checks a counterexample)."""
    names = [m.name for m in pkgutil.walk_packages(verigan.__path__, "verigan.") if m.name not in TORCH_MODULES]
    assert "verigan.cli.run" in names and "verigan.networks.torch" in names
    code = BLOCK.format(missing=("torch", "onnxruntime"))
    code += "import importlib\nfor name in sys.argv[1:]:\n    importlib.import_module(name)\n"
    run = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    check = NO_TORCH + "import importlib\nimportlib.import_module('verigan.learning.cgan')\n"
    assert (
        "No module named 'torch'"
        in subprocess.run([sys.executable, "-c", check], capture_output=True, text=True).stderr
    )


def test_help_and_bounds_work_without_torch(tmp_path, rng):
    for argv in (["--help"], ["run", "--help"], ["train", "--help"], ["train", "controller", "--help"]):
        run = _verigan(*argv)
        assert run.returncode == 0 and "Usage:" in run.stdout, (argv, run.stderr)
    net = tmp_path / "full.nnet"
    save_nnet(random_network(rng, [4, 6, 2]), net)
    out = tmp_path / "b.npz"
    run = _verigan(*bounds_args(net, out, (2, 2), "--max-splits", "10", "--workers", "1"))
    assert run.returncode == 0, run.stderr
    with np.load(out) as d:
        assert np.isfinite(d["phi_min"]).all() and np.all(d["phi_min"] <= d["phi_max"])


def _one_line(run, *fragments):
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr and run.stderr.startswith("verigan: error: "), run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
    for fragment in fragments:
        assert fragment in run.stderr, run.stderr


def test_train_and_pt_files_say_how_to_get_torch(tmp_path, rng):
    data = tmp_path / "renders.h5"
    data.write_bytes(b"")
    _one_line(_verigan("train", "controller", "--data", data, "--out", tmp_path / "t"), "verigan train " + HINT)
    pt = tmp_path / "net.pt"
    pt.write_bytes(b"not read: torch is missing")
    _one_line(_verigan("net", "info", pt), f"{pt}: reading a .pt file {HINT}")
    nnet = tmp_path / "n.nnet"
    save_nnet(random_network(rng, [2, 3, 1]), nnet)
    _one_line(_verigan("net", "convert", nnet, tmp_path / "n.pt"), f"{tmp_path / 'n.pt'}: writing a .pt file {HINT}")
