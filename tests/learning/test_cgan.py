import pytest
import torch

from tests.learning._data import synthetic
from verigan._errors import InputError, StoreError
from verigan.learning import RunDirectory, load_gan, orthogonal_regularizer, save_gan, train_gan
from verigan.learning.cgan import Discriminator, Generator, build_gan
from verigan.learning.profiles import GanConfig

CONFIG = GanConfig(epochs=3, batch_size=16, g_channels=32, d_width=4, grid_every=1)


@pytest.fixture(scope="module")
def data():
    return synthetic(64, 0)


def test_shapes_and_image_range():
    g, d = build_gan(CONFIG, seed=0)
    z = torch.rand(5, 2) * 2 - 1
    s = torch.tensor([[-11.0, -30.0], [0.0, 0.0], [11.0, 30.0], [3.0, -7.0], [-5.0, 12.0]])
    images = g(z, s)
    assert images.shape == (5, 8, 16)
    assert images.min() >= -1 and images.max() <= 1
    assert d(images, s).shape == (5,)
    assert g.c_latent == 1 and g.c_state == 31
    paper = Generator(512)
    assert (paper.c_latent, paper.c_state) == (16, 496)


def test_generator_channels_must_split():
    with pytest.raises(InputError, match="multiple of 32"):
        Generator(40)


def test_orthogonal_initialisation():
    g, _ = build_gan(CONFIG, seed=0)
    w = g.state.weight.detach()  # (62, 2): orthonormal columns
    assert torch.allclose(w.T @ w, torch.eye(2), atol=1e-5)


def test_orthogonal_regularizer_is_zero_exactly_on_orthogonal_matrices():
    q, _ = torch.linalg.qr(torch.randn(6, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64))
    for w in (q, q[:, :3], q[:3, :]):
        layer = torch.nn.Linear(w.shape[1], w.shape[0], dtype=torch.float64)
        with torch.no_grad():
            layer.weight.copy_(w)
        assert float(orthogonal_regularizer(layer).detach()) < 1e-20
        with torch.no_grad():
            layer.weight.mul_(1.1)
        assert float(orthogonal_regularizer(layer).detach()) > 1e-2


def test_spectral_norm_bounds_the_largest_singular_value():
    d = Discriminator(8, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():  # scale the raw weights up, so that the normalisation has work to do
        for conv in d.convs:
            conv.parametrizations.weight.original.mul_(5.0)
    d.train()
    x, s = torch.rand(4, 8, 16), torch.rand(4, 2)
    for _ in range(200):  # each training-mode forward runs one power iteration
        d(x, s)
    layers = [d.state, *d.convs]
    for layer in layers:
        raw = layer.parametrizations.weight.original
        assert torch.linalg.svdvals(raw.reshape(raw.shape[0], -1))[0] > 1.5 or layer is d.state
        sigma = torch.linalg.svdvals(layer.weight.detach().reshape(layer.weight.shape[0], -1))[0]
        assert abs(float(sigma) - 1.0) < 1e-3


def test_same_seed_same_gan(data):
    a, b = (train_gan(data, GanConfig(**{**CONFIG.__dict__, "epochs": 1}), seed=5) for _ in range(2))
    for (k, u), v in zip(a.generator.state_dict().items(), b.generator.state_dict().values(), strict=True):
        assert torch.equal(u, v), k
    c = train_gan(data, GanConfig(**{**CONFIG.__dict__, "epochs": 1}), seed=6)
    assert not torch.equal(a.generator.state.weight, c.generator.state.weight)


class _Stop(Exception):
    pass


def test_resume_equals_uninterrupted_with_grids(tmp_path, data):
    straight = train_gan(data, CONFIG, seed=2)

    def stop(stage, done, total, info):
        if done == 1:
            raise _Stop

    run = RunDirectory(tmp_path)
    with pytest.raises(_Stop):
        train_gan(data, CONFIG, seed=2, run=run, progress=stop)
    resumed = train_gan(data, CONFIG, seed=2, run=run, resume=True)
    assert resumed.history == straight.history
    for module in ("generator", "discriminator"):
        sa, sb = getattr(resumed, module).state_dict(), getattr(straight, module).state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert sorted(p.name for p in (tmp_path / "samples").glob("*.png")) == [f"gan_epoch_{e:04d}.png" for e in (1, 2, 3)]


def test_save_and_load(tmp_path, data):
    result = train_gan(data, GanConfig(**{**CONFIG.__dict__, "epochs": 1}), seed=0)
    save_gan(result, tmp_path / "gan.pt")
    back = load_gan(tmp_path)
    z, s = torch.rand(3, 2), torch.rand(3, 2)
    with torch.no_grad():
        assert torch.equal(back.generator(z, s), result.generator(z, s))
        assert torch.equal(back.discriminator(back.generator(z, s), s), result.discriminator(result.generator(z, s), s))
    assert back.config == result.config
    with pytest.raises(InputError, match="no trained GAN"):
        load_gan(tmp_path / "elsewhere")
    torch.save({"config": {}}, tmp_path / "bad.pt")
    with pytest.raises(StoreError, match="bad.pt"):
        load_gan(tmp_path / "bad.pt")


def test_pretrain_epochs_lower_the_l1_then_the_game_starts(data):
    config = GanConfig(epochs=1, batch_size=16, g_channels=32, d_width=4, pretrain_lr=3e-3, pretrain_epochs=6)
    history = train_gan(data, config, seed=0).history
    assert len(history) == 7 and "d_loss" in history[-1]
    assert history[5]["pretrain_l1"] < 0.8 * history[0]["pretrain_l1"]
