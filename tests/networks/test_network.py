import numpy as np
import pytest

from tests._float32 import assert_close_to_exact
from tests._nets import random_network
from verigan import InputError, ProblemError
from verigan.networks import Network


def reference_eval(net: Network, x):
    h = np.clip(x, *net.domain) if net.domain is not None else x
    h = (h - net.input_offset) / net.input_scale
    for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        h = w @ h + b
        if k < len(net.weights) - 1:
            h = np.maximum(h, 0)
    return h * net.output_scale + net.output_offset


def test_evaluate_matches_per_sample_reference(rng):
    net = random_network(rng, [3, 7, 5, 2])
    net = Network(net.weights, net.biases, [0.1, -0.2, 0.3], [2.0, 0.5, 1.5], [1.0, -1.0], [3.0, 0.5])
    x = rng.normal(size=(50, 3))
    y = net.evaluate(x)
    expected = np.array([reference_eval(net, xi) for xi in x])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(net.fused().evaluate(x), y, rtol=0, atol=1e-12)
    assert not net.fused().has_transforms and net.has_transforms


def test_float32_evaluation_is_float32_and_close(rng):
    net = random_network(rng, [4, 16, 3])
    x = rng.normal(size=(10, 4))
    y32 = net.evaluate(x, dtype=np.float32)
    assert y32.dtype == np.float32
    assert_close_to_exact(y32, net, x, np.float32)


def test_batched_shapes(rng):
    net = random_network(rng, [4, 8, 2])
    assert net.evaluate(rng.normal(size=(3, 5, 4))).shape == (3, 5, 2)
    with pytest.raises(InputError, match="takes 4"):
        net.evaluate(np.zeros((2, 3)))


def test_network_is_immutable(rng):
    net = random_network(rng, [2, 3, 1])
    with pytest.raises(ValueError):
        net.weights[0][0, 0] = 1.0
    with pytest.raises(AttributeError):
        net.weights = ()


def test_invalid_networks_are_refused():
    with pytest.raises(InputError, match="layer 2: takes 3 inputs"):
        Network((np.ones((2, 2)), np.ones((1, 3))), (np.ones(2), np.ones(1)))
    with pytest.raises(InputError, match="NaN"):
        Network((np.array([[np.nan]]),), (np.zeros(1),))
    with pytest.raises(InputError, match="bias shape"):
        Network((np.ones((2, 2)),), (np.ones(3),))


def test_restrict_box_intersects_and_refuses_outside(rng):
    net = random_network(rng, [2, 3, 1]).with_domain([-1, -1], [1, 1])
    lo, hi = net.restrict_box(np.array([[-2.0, 0.0]]), np.array([[0.5, 3.0]]))
    np.testing.assert_array_equal(lo, [[-1.0, 0.0]])
    np.testing.assert_array_equal(hi, [[0.5, 1.0]])
    with pytest.raises(ProblemError, match="outside the network's domain in input 1"):
        net.restrict_box(np.array([0.0, 2.0]), np.array([0.5, 3.0]))


def test_then_affine_folds_a_linear_law(rng):
    net = random_network(rng, [3, 6, 2])
    law = net.then_affine([[-0.74, -0.44]])
    x = rng.normal(size=(20, 3))
    np.testing.assert_allclose(law.evaluate(x)[:, 0], net.evaluate(x) @ np.array([-0.74, -0.44]), atol=1e-12)


def test_then_affine_refuses_non_finite_or_overflowing_maps(rng):
    net = random_network(rng, [3, 6, 2])
    for matrix, offset in (([[np.nan, 1.0]], None), ([[1.0, 1.0]], [np.inf])):
        with pytest.raises(InputError, match="affine map after the network .* NaN or infinite"):
            net.then_affine(matrix, offset)
    with pytest.raises(InputError, match="overflows float64"):
        Network((np.full((2, 3), 2.0),), (np.zeros(2),)).then_affine([[1e308, 1e308]])
