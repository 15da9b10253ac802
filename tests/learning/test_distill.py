import numpy as np
import pytest
import torch

from tests.learning._data import synthetic
from verigan._errors import InputError
from verigan.learning import RunDirectory, distill, train_gan
from verigan.learning.distillation import mlp_inputs, teacher_cache
from verigan.learning.profiles import STATE_STD, DistillConfig, GanConfig
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet, save_nnet

CONFIG = DistillConfig(hidden=(16, 16), steps=60, batch_size=32, lr=3e-3, cache_size=512, checkpoint_every=20)


@pytest.fixture(scope="module")
def data():
    return synthetic(64, 0)


@pytest.fixture(scope="module")
def gan(data):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return train_gan(data, GanConfig(epochs=1, batch_size=16, g_channels=32, d_width=4), seed=0)
    finally:
        torch.set_num_threads(threads)


def test_published_input_scale_is_the_state_std():
    assert PUBLISHED_INPUT_SCALE == (1.0, 1.0, *STATE_STD)


def test_supervised_lowers_the_teacher_l1_and_matches_the_teacher(gan):
    result = distill(gan, CONFIG, mode="supervised", seed=0)
    assert result.history[-1]["l1"] < 0.7 * result.history[0]["l1"]
    z, s, images = teacher_cache(gan, 256, torch.Generator().manual_seed(9))
    with torch.no_grad():
        err = float(torch.mean(torch.abs(result.model(mlp_inputs(z, s)) - images)))
    assert err < 0.7 * result.history[0]["l1"]


def test_exported_generator_conventions(tmp_path, gan):
    result = distill(gan, DistillConfig(hidden=(8,), steps=2, batch_size=8, cache_size=32, checkpoint_every=2), seed=0)
    net = result.network
    assert net.layer_sizes == (4, 8, 128)
    save_nnet(net, tmp_path / "g.nnet")
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-1, 1, (20, 2)), rng.uniform(-11, 11, 20), rng.uniform(-30, 30, 20)])
    with torch.no_grad():
        expected = result.model(mlp_inputs(torch.tensor(x[:, :2]).float(), torch.tensor(x[:, 2:]).float()))
    applied = load_nnet(tmp_path / "g.nnet", normalization="apply")
    ignored = load_nnet(tmp_path / "g.nnet", normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    assert np.allclose(applied.evaluate(x), expected.double().numpy(), atol=1e-5)
    assert np.allclose(ignored.evaluate(x), applied.evaluate(x), rtol=0, atol=1e-12)
    assert np.array_equal(applied.domain[0], [-1, -1, -11, -30]) and np.array_equal(applied.domain[1], [1, 1, 11, 30])


class _Stop(Exception):
    pass


@pytest.mark.parametrize("mode", ["supervised", "adversarial"])
def test_resume_equals_uninterrupted_and_determinism(tmp_path, gan, data, mode):
    config = DistillConfig(
        hidden=(16,), steps=30, batch_size=16, cache_size=128, checkpoint_every=10, adversarial_epochs=3
    )
    straight = distill(gan, config, mode=mode, data=data, seed=4)
    again = distill(gan, config, mode=mode, data=data, seed=4)
    assert straight.history == again.history

    def stop(stage, done, total, info):
        if done == 1:
            raise _Stop

    run = RunDirectory(tmp_path)
    with pytest.raises(_Stop):
        distill(gan, config, mode=mode, data=data, seed=4, run=run, progress=stop)
    resumed = distill(gan, config, mode=mode, data=data, seed=4, run=run, resume=True)
    assert resumed.history == straight.history
    for u, v in zip(resumed.network.weights, straight.network.weights, strict=True):
        assert np.array_equal(u, v)
    assert list((tmp_path / "samples").glob(f"{mode}_*.png"))


def test_teacher_is_not_trained(gan, data):
    before = {k: v.clone() for k, v in gan.discriminator.state_dict().items()}
    distill(gan, DistillConfig(hidden=(8,), adversarial_epochs=1, batch_size=16), mode="adversarial", data=data)
    distill(gan, DistillConfig(hidden=(8,), steps=3, batch_size=8, cache_size=32, checkpoint_every=3), seed=0)
    after = gan.discriminator.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_mode_errors(gan):
    with pytest.raises(InputError, match="supervised, adversarial"):
        distill(gan, CONFIG, mode="both")
    with pytest.raises(InputError, match="needs the training images"):
        distill(gan, CONFIG, mode="adversarial")
