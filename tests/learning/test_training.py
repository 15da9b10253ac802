import numpy as np
import pytest
import torch
from PIL import Image

from tests.learning._data import synthetic, write_h5
from verigan._errors import InputError, StoreError
from verigan.learning import RunDirectory, read_training_data
from verigan.learning._training import check_resume, mlp, sequential_to_network
from verigan.learning.profiles import ControllerConfig


def test_read_training_data_round_trip(tmp_path):
    data = synthetic(10, 0)
    write_h5(tmp_path / "d.h5", data)
    back = read_training_data(tmp_path / "d.h5")
    assert np.array_equal(back.states, data.states) and np.array_equal(back.images, data.images)


def test_read_training_data_accepts_julia_orientation(tmp_path):
    import h5py

    data = synthetic(5, 0)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        f["X_train"] = data.states.T
        f["y_train"] = data.images.transpose(2, 1, 0)
    back = read_training_data(tmp_path / "d.h5")
    assert np.array_equal(back.states, data.states) and np.array_equal(back.images, data.images)


@pytest.mark.parametrize(
    "content, message",
    [
        ({"X_train": np.zeros((4, 3))}, "no dataset 'y_train'"),
        ({"X_train": np.zeros((4, 3)), "y_train": np.zeros((4, 8, 8))}, r"expected \(N, 8, 16\)"),
        (
            {"X_train": np.zeros((4, 3)), "y_train": np.full((4, 8, 16), 255.0)},
            r"expected images in \[0, 1\]",
        ),
        ({"X_train": np.full((4, 3), np.nan), "y_train": np.zeros((4, 8, 16))}, "NaN"),
        ({"X_train": np.zeros((0, 3)), "y_train": np.zeros((0, 8, 16))}, "no images to train on"),
    ],
)
def test_read_training_data_errors_name_the_file(tmp_path, content, message):
    import h5py

    with h5py.File(tmp_path / "bad.h5", "w") as f:
        for k, v in content.items():
            f[k] = v
    with pytest.raises(InputError, match=message) as info:
        read_training_data(tmp_path / "bad.h5")
    assert "bad.h5" in str(info.value)


def test_read_training_data_missing_and_not_hdf5(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_training_data(tmp_path / "none.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(InputError, match="not an HDF5 file"):
        read_training_data(tmp_path / "text.h5")


def test_run_directory_checkpoint_and_grid(tmp_path):
    run = RunDirectory(tmp_path / "run")
    assert run.load_checkpoint() is None
    run.save_checkpoint({"a": torch.arange(3)})
    assert torch.equal(run.load_checkpoint()["a"], torch.arange(3))
    assert not list((tmp_path / "run").glob("*.tmp"))
    out = run.save_grid("g", np.random.default_rng(0).uniform(0, 1, (10, 8, 16)), cols=4)
    with Image.open(out) as image:
        assert image.size == (4 * 65 + 1, 3 * 33 + 1)


def test_corrupt_checkpoint_is_a_store_error(tmp_path):
    run = RunDirectory(tmp_path)
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(StoreError, match="checkpoint.pt"):
        run.load_checkpoint()


def test_check_resume_refuses_other_settings():
    ok = {"kind": "controller", "config": {"epochs": 5, "batch_size": 256, "lr": 1e-3, "hidden": (16, 8, 8)}}
    check_resume({**ok, "seed": 1}, kind="controller", config=ControllerConfig(epochs=9), seed=1, where=None)
    with pytest.raises(StoreError, match="other settings"):
        check_resume({**ok, "seed": 2}, kind="controller", config=ControllerConfig(), seed=1, where=None)
    with pytest.raises(StoreError, match="is for 'gan'"):
        check_resume({**ok, "kind": "gan", "seed": 1}, kind="controller", config=ControllerConfig(), seed=1, where=None)


def test_mlp_is_orthogonal_and_exports_exactly():
    model = mlp((6, 5, 3), generator=torch.Generator().manual_seed(0))
    w = model[0].weight.detach()
    assert torch.allclose(w @ w.T, torch.eye(5), atol=1e-5)
    net = sequential_to_network(model)
    x = np.random.default_rng(0).normal(size=(7, 6))
    with torch.no_grad():
        expected = model(torch.tensor(x, dtype=torch.float64).float()).double().numpy()
    assert np.allclose(net.evaluate(x), expected, atol=1e-5)
