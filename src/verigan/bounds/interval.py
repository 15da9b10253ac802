"""Interval arithmetic (IBP): the cheapest sound bounds, and the fallback for intermediate bounds."""

from __future__ import annotations

import numpy as np

from verigan._typing import Array
from verigan.bounds.base import Bounds, Domain, Layers


def interval_preactivations(layers: Layers, lower: Array, upper: Array) -> list[tuple[Array, Array]]:
    """Interval bounds ``(l, u)`` of every layer's pre-activation, each ``(B, n_k)``."""
    centre = (lower + upper) / 2
    radius = (upper - lower) / 2
    out = []
    last = len(layers.weights) - 1
    for k, (w, b, w_abs) in enumerate(zip(layers.weights, layers.biases, layers.abs_weights, strict=True)):
        centre = centre @ w.T + b
        radius = radius @ w_abs.T
        l, u = centre - radius, centre + radius
        out.append((l, u))
        if k < last:
            l, u = np.maximum(l, 0), np.maximum(u, 0)
            centre, radius = (l + u) / 2, (u - l) / 2
    return out


class Interval(Domain):
    """Interval arithmetic: each layer maps a box to the smallest box containing its affine image."""

    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        l, u = interval_preactivations(layers, lower, upper)[-1]
        return Bounds(l, u)
