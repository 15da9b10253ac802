"""DeepZ zonotopes (Singh et al. 2018), the paper's bound method.

A zonotope is ``{c + G^T e : e in [-1, 1]^g}`` with centre ``c`` ``(B, n)`` and generators ``G`` ``(B, g, n)``.
Affine layers map it exactly. An unstable ReLU (``l < 0 < u``) is replaced by the minimal-area parallelogram
``y = λ x + μ ± μ`` with ``λ = u / (u - l)``, ``μ = -λ l / 2``: one new generator per unstable neuron.

The first ``n_in`` generators are the input box's own (``x = mid + rad * e[:n_in]``); the rest are error
terms. Batched over boxes, each box's new error terms are packed into slots ``0..c_b - 1`` of the layer's
block (``c_b`` its number of unstable neurons), so a layer adds ``max_b c_b`` generators, not one per neuron:
small boxes have few unstable neurons and stay cheap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verigan._typing import Array
from verigan.bounds.base import Bounds, Domain, Layers


@dataclass(frozen=True)
class ZonotopePass:
    """Pre-activation bounds of the hidden layers, the output zonotope, and the output's interval bounds.

    Every pre-activation bound is intersected with interval arithmetic run alongside on the tightened
    bounds, so no bound here is looser than `Interval`'s.
    """

    preactivations: list[tuple[Array, Array]]
    centre: Array
    generators: Array
    interval: tuple[Array, Array]

    def output_bounds(self) -> tuple[Array, Array]:
        radius = np.abs(self.generators).sum(axis=1)
        return (
            np.maximum(self.centre - radius, self.interval[0]),
            np.minimum(self.centre + radius, self.interval[1]),
        )


def propagate_zonotope(layers: Layers, lower: Array, upper: Array) -> ZonotopePass:
    """DeepZ through every layer; hidden pre-activation bounds are kept for CROWN's backward pass.

    Generators are stored generator-first, ``(g, B, n)``, so that each layer's block is contiguous. A ReLU's
    new error terms are kept as (slot value, neuron index) pairs and enter the next layer as rows of its
    weight matrix scaled by ``μ`` (a gather, not a product with a mostly-zero block).
    """
    batch, n = lower.shape
    centre = (lower + upper) / 2
    generators = np.zeros((n, batch, n))
    idx = np.arange(n)
    generators[idx, :, idx] = ((upper - lower) / 2).T
    pending = None
    post_l, post_u = lower, upper
    preactivations = []
    last = len(layers.weights) - 1
    for k, (w, b, w_abs, w_t) in enumerate(
        zip(layers.weights, layers.biases, layers.abs_weights, layers.transposed, strict=True)
    ):
        m = w.shape[0]
        centre = centre @ w.T + b
        g = generators.shape[0]
        extra = 0 if pending is None else pending[0].shape[0]
        out = np.empty((g + extra, batch, m))
        np.matmul(generators.reshape(g * batch, -1), w.T, out=out[:g].reshape(g * batch, m))
        if extra:
            mu, neuron = pending
            np.multiply(w_t[neuron], mu[:, :, None], out=out[g:])
        generators = out
        box_centre = ((post_l + post_u) / 2) @ w.T + b
        box_radius = ((post_u - post_l) / 2) @ w_abs.T
        interval = (box_centre - box_radius, box_centre + box_radius)
        if k == last:
            break
        radius = np.abs(generators).sum(axis=0)
        l = np.maximum(centre - radius, interval[0])
        u = np.minimum(centre + radius, interval[1])
        preactivations.append((l, u))
        centre, pending = _relu(centre, generators, l, u)
        post_l, post_u = np.maximum(l, 0), np.maximum(u, 0)
    return ZonotopePass(preactivations, centre, np.swapaxes(generators, 0, 1), interval)


def _relu(centre: Array, generators: Array, l: Array, u: Array):
    """Apply DeepZ's ReLU in place on ``generators`` ``(g, B, n)``; return the new centre and error terms."""
    unstable = (l < 0) & (u > 0)
    lam = np.where(unstable, u / np.where(unstable, u - l, 1.0), (l >= 0).astype(np.float64))
    mu = np.where(unstable, -lam * l / 2, 0.0)
    centre = lam * centre + mu
    generators *= lam[None, :, :]
    counts = unstable.sum(axis=1)
    width = int(counts.max()) if counts.size else 0
    if not width:
        return centre, None
    box, neuron = np.nonzero(unstable)
    slot = (np.cumsum(unstable, axis=1) - 1)[box, neuron]
    values = np.zeros((width, centre.shape[0]))
    index = np.zeros((width, centre.shape[0]), dtype=np.int64)
    values[slot, box] = mu[box, neuron]
    index[slot, box] = neuron
    return centre, (values, index)


class Zonotope(Domain):
    """DeepZ: exact affine transformers, the area-optimal ReLU relaxation, new error terms per neuron."""

    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        return Bounds(*propagate_zonotope(layers, lower, upper).output_bounds())
