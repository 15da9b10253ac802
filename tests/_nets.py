"""Small random networks for tests."""

from __future__ import annotations

import numpy as np

from verigan.networks import Network


def random_network(rng, sizes, scale=1.0) -> Network:
    """A random ReLU network with the given layer sizes (He-like weights, small biases)."""
    weights, biases = [], []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        weights.append(rng.normal(0, scale * np.sqrt(2.0 / n_in), (n_out, n_in)))
        biases.append(rng.normal(0, 0.3, n_out))
    return Network(tuple(weights), tuple(biases))
