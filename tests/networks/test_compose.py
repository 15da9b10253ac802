import numpy as np
import pytest

from tests._nets import random_network
from tests._shared import published
from verigan import InputError
from verigan.networks import PUBLISHED_INPUT_SCALE, Network, clip_layer, compose, load_nnet


def _clip_eval(x, p, q, r, t):
    return np.maximum(x @ p.T + q, 0) @ r.T + t


def test_clip_layer_is_exact_in_every_regime(rng):
    big = np.finfo(np.float64).max
    lower = np.array([0.0, -np.inf, -1.0, -np.inf, -big, -big, -3e6, -3e6])
    upper = np.array([1.0, 2.0, np.inf, np.inf, big, 0.5, 3e6, np.inf])
    p, q, r, t = clip_layer(lower, upper)
    assert p.shape[0] == 2 + 1 + 1 + 2 + 2 + 1 + 4 + 3  # ±float64 max counts as no bound
    x = rng.normal(0, 5, size=(1000, 8))
    x[:10] = np.array([0.0, 2.0, -1.0, 0.0, 0.0, 0.5, 3e6, -3e6])  # on the bounds
    np.testing.assert_allclose(_clip_eval(x, p, q, r, t), np.clip(x, lower, upper), rtol=0, atol=1e-14)
    far = rng.normal(0, 1e7, size=(1000, 8))
    np.testing.assert_allclose(_clip_eval(far, p, q, r, t), np.clip(far, lower, upper), rtol=1e-15, atol=1e-8)


def test_composition_equals_the_chain(rng):
    g = random_network(rng, [3, 8, 6, 5])
    g = Network(g.weights, g.biases, [0.1, 0.0, -0.2], [1.0, 2.0, 4.0], 0.3, 2.0, domain=([-1] * 3, [1] * 3))
    c = random_network(rng, [5, 7, 4, 2])
    c = Network(c.weights, c.biases, 0.25, 0.5, [1.0, -1.0], [3.0, 0.5])
    net = compose(g, c, image_scale=0.5, image_shift=0.5)
    assert net.layer_sizes == (3, 8, 6, 7, 4, 2)  # G's last layer merged with the controller's first
    np.testing.assert_array_equal(net.input_scale, g.input_scale)
    x = rng.uniform(-1.5, 1.5, size=(500, 3))
    chain = c.evaluate(0.5 * g.evaluate(x) + 0.5)
    np.testing.assert_allclose(net.evaluate(x), chain, rtol=0, atol=1e-11)


def test_controller_domain_is_clipped_exactly(rng):
    g = random_network(rng, [2, 6, 4], scale=3.0)
    c = random_network(rng, [4, 5, 1])
    c = c.with_domain([0.0, 0.0, -np.inf, -0.5], [1.0, 1.0, 0.25, np.inf])
    net = compose(g, c)
    assert net.layer_sizes == (2, 6, 2 + 2 + 1 + 1, 5, 1)
    x = rng.normal(0, 2, size=(2000, 2))
    images = g.evaluate(x)
    assert np.mean((images < 0) | (images > 1)) > 0.2  # the clip is really exercised
    np.testing.assert_allclose(net.evaluate(x), c.evaluate(images), rtol=0, atol=1e-12)
    # Without the exact clip the composition would be a different function.
    unclipped = compose(g, Network(c.weights, c.biases))
    assert np.abs(unclipped.evaluate(x) - c.evaluate(images)).max() > 1e-3


def test_control_law_is_folded_into_the_last_layer(rng):
    g, c = random_network(rng, [4, 6, 3]), random_network(rng, [3, 5, 2])
    phi = compose(g, c, [-0.74, -0.44])
    assert phi.n_outputs == 1
    x = rng.normal(size=(100, 4))
    y = c.evaluate(g.evaluate(x))
    np.testing.assert_allclose(phi.evaluate(x)[:, 0], -0.74 * y[:, 0] - 0.44 * y[:, 1], rtol=0, atol=1e-12)
    both = compose(g, c, [[1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(both.evaluate(x), np.column_stack([y[:, 0], y.sum(1)]), rtol=0, atol=1e-12)
    single = compose(random_network(rng, [4, 3]), random_network(rng, [3, 2]), [1.0, 2.0])
    assert single.layer_sizes == (4, 1)


def test_mismatches_name_both_networks_and_sizes(rng):
    g, c = random_network(rng, [4, 6, 3]), random_network(rng, [5, 2])
    with pytest.raises(InputError, match="G.nnet has 3 outputs, but C.nnet takes 5 inputs"):
        compose(g, c, names=("G.nnet", "C.nnet"))
    c = random_network(rng, [3, 2])
    with pytest.raises(InputError, match="control law has 3 coefficients per output, but controller has 2"):
        compose(g, c, [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="scalars or have 3 entries"):
        compose(g, c, image_scale=[1.0, 2.0])
    with pytest.raises(InputError, match="must be finite"):
        compose(g, c, image_shift=np.nan)


def test_published_composition_reproduces_full_mlp_supervised(rng):
    generator = load_nnet(published("supervised_mlp.nnet"), normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    controller = load_nnet(published("TinyTaxiNet.nnet"), normalization="ignore")
    full = load_nnet(published("full_mlp_supervised.nnet"), normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    net = compose(generator, controller, image_scale=0.5, image_shift=0.5)
    assert net.layer_sizes == full.layer_sizes
    n = 10_000
    x = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-11, 11, n), rng.uniform(-30, 30, n)])
    expected = full.evaluate(x)
    np.testing.assert_allclose(net.evaluate(x), expected, rtol=0, atol=1e-5)
    # The convention matters: the generator's [-1, 1] image fed unscaled is far off.
    assert np.abs(compose(generator, controller).evaluate(x[:100]) - expected[:100]).max() > 1.0
    phi = compose(generator, controller, [-0.74, -0.44], image_scale=0.5, image_shift=0.5)
    np.testing.assert_allclose(phi.evaluate(x)[:, 0], expected @ [-0.74, -0.44], rtol=0, atol=1e-5)
