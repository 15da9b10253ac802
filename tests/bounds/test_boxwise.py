"""The compiled per-box bound kernel (`verigan.bounds._boxwise`) against the numpy reference and the function."""

import numpy as np
import pytest

from tests._nets import random_network
from verigan.bounds import Layers, objective_upper
from verigan.bounds.linear import Enclosure
from verigan.bounds.zonotope import propagate_zonotope


def _boxes(rng, n, batch, width):
    centre = rng.uniform(-1, 1, (batch, n))
    half = rng.uniform(0, width, (batch, n))
    return centre - half, centre + half


def _hidden_preactivations(layers, x):
    """Every hidden layer's pre-activations at points ``x``, one row per point, all layers side by side."""
    out, h = [], x
    for k in range(len(layers.weights) - 1):
        z = h @ layers.transposed[k] + layers.biases[k]
        out.append(z)
        h = np.maximum(z, 0)
    return np.concatenate(out, axis=1)


@pytest.mark.parametrize("steps", [0, 3])
def test_kernel_matches_the_numpy_reference(rng, steps):
    """Same DeepZ + CROWN bounds as `Enclosure.objective_upper` on the float32 DeepZ pass with its interval pass,
    up to the rounding radius the kernel counts per box (never more than a small share of the gap to the
    centre's value)."""
    for seed in range(6):
        net = random_network(np.random.default_rng(seed), [3, 12, 10, 8, 2])
        layers = Layers.of(net)
        lo, hi = _boxes(rng, 3, 40, 0.3)
        c = rng.standard_normal((40, 2))
        ob = objective_upper(layers, lo, hi, c, steps)
        ref = Enclosure(layers, lo, hi, propagate_zonotope(layers, lo, hi, np.float32))
        rb = ref.objective_upper(c, steps)
        centre = (net.evaluate((lo + hi) / 2) * c).sum(axis=1)
        assert np.all(np.abs(ob.bound - rb.bound) <= 0.02 * (rb.bound - centre) + 1e-9)
        assert (ob.live <= rb.live).all()  # the kernel's pre-activation bounds are never wider
        np.testing.assert_allclose(ob.values[:, 0], centre, rtol=1e-12, atol=1e-12)
        corner = np.where(ob.direction >= 0, hi, lo)
        np.testing.assert_allclose(ob.values[:, 1], (net.evaluate(corner) * c).sum(axis=1), rtol=1e-12, atol=1e-12)


def test_kernel_dead_neurons_are_dead_and_bounds_hold(rng):
    """Every neuron the kernel calls dead is non-positive at dense samples of its box; the bound holds there,
    with and without candidates and warm-start slopes taken from a containing box."""
    for seed in range(5):
        net = random_network(np.random.default_rng(seed + 10), [4, 16, 16, 12, 1])
        layers = Layers.of(net)
        lo, hi = _boxes(rng, 4, 24, 0.4)
        c = rng.choice([-1.0, 1.0], (24, 1))
        parent = objective_upper(layers, lo, hi, c, 3)
        mid = (lo + hi) / 2
        sub_lo, sub_hi = lo, np.where(rng.random(lo.shape) < 0.5, mid, hi)
        child = objective_upper(layers, sub_lo, sub_hi, c, 3, None, True, parent.slopes, parent.live)
        for ob, a, b in ((parent, lo, hi), (child, sub_lo, sub_hi)):
            for i in range(a.shape[0]):
                x = rng.uniform(a[i], b[i], (400, 4))
                pre = _hidden_preactivations(layers, x)
                assert (pre[:, ~ob.live[i]] <= 1e-12).all()
                assert ((net.evaluate(x) * c[i]).sum(axis=1) <= ob.bound[i]).all()
