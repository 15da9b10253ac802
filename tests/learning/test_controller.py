import numpy as np
import pytest
import torch

from tests.learning._data import synthetic
from verigan.learning import RunDirectory, controller_mae, train_controller
from verigan.learning.profiles import STATE_STD, ControllerConfig
from verigan.networks import load_nnet, save_nnet, save_onnx
from verigan.networks.onnx import load_onnx

CONFIG = ControllerConfig(epochs=4, batch_size=32, lr=3e-3)


@pytest.fixture(scope="module")
def data():
    return synthetic(256, 0)


def test_architecture_and_conventions(data):
    result = train_controller(data, ControllerConfig(epochs=1, batch_size=64), seed=0)
    net = result.network
    assert net.layer_sizes == (128, 16, 8, 8, 2)
    assert not net.has_transforms
    assert np.array_equal(net.domain[0], np.zeros(128)) and np.array_equal(net.domain[1], np.ones(128))
    x = data.images[:5].reshape(5, 128)
    with torch.no_grad():
        normalised = result.model(torch.tensor(x)).double().numpy()
    assert np.allclose(net.evaluate(x), normalised * np.array(STATE_STD), atol=1e-4)


def test_training_lowers_the_loss(data):
    result = train_controller(data, CONFIG, seed=0)
    assert result.history[-1]["loss"] < 0.8 * result.history[0]["loss"]
    first = train_controller(data, ControllerConfig(epochs=1, batch_size=32, lr=3e-3), seed=0)
    assert sum(controller_mae(result.network, data)) < sum(controller_mae(first.network, data))


def test_same_seed_same_weights_other_seed_other_weights(data):
    a, b = (train_controller(data, ControllerConfig(epochs=2, batch_size=64), seed=3) for _ in range(2))
    c = train_controller(data, ControllerConfig(epochs=2, batch_size=64), seed=4)
    assert all(np.array_equal(u, v) for u, v in zip(a.network.weights, b.network.weights, strict=True))
    assert not np.array_equal(a.network.weights[0], c.network.weights[0])


class _Stop(Exception):
    pass


def test_resume_equals_uninterrupted(tmp_path, data):
    straight = train_controller(data, CONFIG, seed=1)

    def stop_after_two(stage, done, total, info):
        if done == 2:
            raise _Stop

    run = RunDirectory(tmp_path)
    with pytest.raises(_Stop):
        train_controller(data, CONFIG, seed=1, run=run, progress=stop_after_two)
    assert run.load_checkpoint()["epoch"] == 2
    resumed = train_controller(data, CONFIG, seed=1, run=run, resume=True)
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in straight.history]
    for u, v in zip(resumed.network.weights, straight.network.weights, strict=True):
        assert np.array_equal(u, v)


def test_exported_nnet_and_onnx_evaluate_like_the_torch_model(tmp_path, data):
    result = train_controller(data, ControllerConfig(epochs=1, batch_size=64), seed=0)
    save_nnet(result.network, tmp_path / "c.nnet")
    save_onnx(result.network, tmp_path / "c.onnx")
    x = data.images[:16].reshape(16, 128).astype(np.float64)
    with torch.no_grad():
        expected = result.model(torch.tensor(x, dtype=torch.float32)).double().numpy() * np.array(STATE_STD)
    assert np.allclose(load_nnet(tmp_path / "c.nnet").evaluate(x), expected, atol=1e-4)
    assert np.allclose(load_onnx(tmp_path / "c.onnx").evaluate(x), expected, atol=1e-4)
