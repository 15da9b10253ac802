"""Linear relaxation bounds (CROWN-style), the engine's default domain.

Intermediate bounds come from the cheaper DeepZ pass (`propagate_zonotope`), which keeps the correlations
between neurons that a forward linear pass loses. Then, for an objective ``c . f(x)``, CROWN's backward pass
replaces each hidden ReLU by a linear bound chosen by the sign of its back-propagated coefficient: the
triangle's upper line ``s (z - l)`` for positive coefficients, an adaptive lower line ``a z`` (``a`` in
{0, 1}, the smaller-area choice) for negative ones, and concretises the resulting linear function of ``x``
over the box. The returned bound is the better of the zonotope's and the backward pass's (never looser than
DeepZ); both are sound, so is their minimum.

Soundness: relu(z) <= s (z - l) holds on [l, u], where the true z lies, and relu(z) >= a z holds for every z
when 0 <= a <= 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verigan._typing import Array
from verigan.bounds.base import Bounds, Domain, Layers, check_boxes, widen
from verigan.bounds.zonotope import ZonotopePass, propagate_zonotope
from verigan.networks.network import Network


@dataclass(frozen=True)
class Relaxation:
    """Per-neuron ReLU relaxation ``lower_slope z <= relu(z) <= upper_slope z + upper_offset``, ``(B, n)``."""

    upper_slope: Array
    upper_offset: Array
    lower_slope: Array


def relaxation(l: Array, u: Array) -> Relaxation:
    """The triangle upper line and the adaptive lower line for pre-activation bounds ``[l, u]``."""
    active = l >= 0
    unstable = (l < 0) & (u > 0)
    s = np.where(unstable, u / np.where(unstable, u - l, 1.0), active.astype(np.float64))
    t = np.where(unstable, -s * l, 0.0)
    a = np.where(unstable, (u >= -l).astype(np.float64), active.astype(np.float64))
    return Relaxation(s, t, a)


def backward(layers: Layers, preactivations, lower: Array, upper: Array, c: Array) -> tuple[Array, Array]:
    """CROWN backward bounds: upper bounds of ``c[:, q] . f(x)`` for ``q`` objectives at once.

    Arguments:
        preactivations: ``(l, u)`` of every hidden layer, each ``(B, n_k)``.
        lower, upper: boxes ``(B, n)``.
        c: objective coefficients ``(B, q, m)``.

    Returns:
        ``(bound (B, q), coefficients (B, q, n))``, no margin; coefficients are the linear map on ``x``.
    """
    constant = c @ layers.biases[-1]
    lam = c @ layers.weights[-1]
    for k in range(len(layers.weights) - 2, -1, -1):
        r = relaxation(*preactivations[k])
        pos, neg = np.maximum(lam, 0), np.minimum(lam, 0)
        constant = constant + (pos * r.upper_offset[:, None, :]).sum(axis=2)
        lam = pos * r.upper_slope[:, None, :] + neg * r.lower_slope[:, None, :]
        constant = constant + lam @ layers.biases[k]
        lam = lam @ layers.weights[k]
    mid, rad = (lower + upper) / 2, (upper - lower) / 2
    bound = constant + (lam * mid[:, None, :]).sum(axis=2) + (np.abs(lam) * rad[:, None, :]).sum(axis=2)
    return bound, lam


def _zonotope_objective(zp: ZonotopePass, c: Array) -> Array:
    """Upper bound of ``c[:, q] . y`` over the output zonotope, ``(B, q)``."""
    projected = zp.generators @ np.swapaxes(c, 1, 2)  # (B, g, q)
    return np.einsum("bm,bqm->bq", zp.centre, c) + np.abs(projected).sum(axis=1)


def gradient_bound(layers: Layers, preactivations, c: Array) -> Array:
    """Upper bound of ``|d(c . f)/dx|`` over the box, per input, ``(B, n)`` (ReluVal's interval gradient).

    A ReLU's derivative lies in [0, 1] where the neuron may be active and is 0 where it is inactive.
    """
    g = np.abs(c) @ layers.abs_weights[-1]
    for k in range(len(layers.weights) - 2, -1, -1):
        g = np.where(preactivations[k][1] > 0, g, 0.0) @ layers.abs_weights[k]
    return g


@dataclass(frozen=True)
class ObjectiveBound:
    """An upper bound of ``c . f`` per box, with what branch and bound needs to branch and to search.

    ``bound`` ``(B,)``; ``gradient`` ``(B, n)`` bounds ``|d(c . f)/dx|`` on the box; ``direction`` ``(B, n)``
    is CROWN's linear map on ``x`` (its sign points to the corner that maximises the linear bound).
    """

    bound: Array
    gradient: Array
    direction: Array


def objective_upper(layers: Layers, lower: Array, upper: Array, c: Array) -> ObjectiveBound:
    """Sound upper bound of ``c . f(x)`` over each box, and a bound on the objective's input gradient.

    Arguments:
        layers: the fused network.
        lower, upper: boxes ``(B, n)`` (already inside the network's domain).
        c: objective coefficients ``(B, m)`` (e.g. +1 to maximise, -1 to minimise a single output).

    Returns:
        `ObjectiveBound`: the best of the DeepZ, CROWN and interval bounds, widened by the rounding margin;
        ``gradient * width`` is ReluVal's smear, the sensitivity used for branching.
    """
    return Enclosure(layers, lower, upper, propagate_zonotope(layers, lower, upper)).objective_upper(c)


@dataclass(frozen=True)
class Enclosure:
    """One DeepZ pass over a batch of boxes, from which objective bounds and linear bounds are both read.

    Built by `enclose`; `objective_upper` and `linear_bounds` are the one-shot forms.
    """

    layers: Layers
    lower: Array
    upper: Array
    zonotope: ZonotopePass

    def linear_bounds(self) -> LinearBounds:
        """`linear_bounds` on this pass's boxes."""
        return _linear_bounds(self)

    def objective_upper(self, c: Array) -> ObjectiveBound:
        """`objective_upper` for objectives ``c`` ``(B, m)`` on this pass's boxes."""
        layers, lower, upper, zp = self.layers, self.lower, self.upper, self.zonotope
        c = c[:, None, :]
        crown, lam = backward(layers, zp.preactivations, lower, upper, c)
        interval = (c[:, 0] * (zp.interval[0] + zp.interval[1]) / 2).sum(axis=1) + (
            np.abs(c[:, 0]) * (zp.interval[1] - zp.interval[0]) / 2
        ).sum(axis=1)
        bound = np.minimum(np.minimum(crown[:, 0], _zonotope_objective(zp, c)[:, 0]), interval)
        return ObjectiveBound(widen(bound, bound)[1], gradient_bound(layers, zp.preactivations, c[:, 0]), lam[:, 0, :])


@dataclass(frozen=True)
class Linear(Domain):
    """CROWN-style backward bounds on every output (both signs), intermediate bounds from DeepZ."""

    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        zp = propagate_zonotope(layers, lower, upper)
        batch, m = zp.centre.shape
        eye = np.eye(m)
        c = np.broadcast_to(np.concatenate([eye, -eye])[None], (batch, 2 * m, m))
        crown, lam = backward(layers, zp.preactivations, lower, upper, c)
        bound = np.minimum(crown, _zonotope_objective(zp, c))
        lo, hi = zp.output_bounds()
        return Bounds(np.maximum(lo, -bound[:, m:]), np.minimum(hi, bound[:, :m]))


@dataclass(frozen=True)
class LinearBounds:
    """Affine bounds on the box: ``A x + b_lower <= f(x) <= A x + b_upper``.

    Shapes: ``A`` ``(B, m, n)``, ``b_*`` ``(B, m)``, in physical input units ``x``. The lower and upper
    functions share their slope (they come from one zonotope); ``A_lower`` and ``A_upper`` are both ``A``.
    """

    A_lower: Array
    b_lower: Array
    A_upper: Array
    b_upper: Array


def enclose(network: Network, lower, upper) -> Enclosure:
    """One DeepZ pass of ``network`` over boxes ``(B, n_in)`` (validated, intersected with its domain)."""
    lower, upper = check_boxes(network, lower, upper)
    layers = Layers.of(network)
    return Enclosure(layers, lower, upper, propagate_zonotope(layers, lower, upper))


def linear_bounds(network: Network, lower, upper) -> LinearBounds:
    """Sound affine lower and upper bounds of every output of ``network`` over each input box.

    The output zonotope's input generators are exact linear terms in ``x``; its error generators, being
    free, are bounded by their absolute sum. Constants are widened by the rounding margin.
    """
    return enclose(network, lower, upper).linear_bounds()


def _linear_bounds(enclosure: Enclosure) -> LinearBounds:
    lower, upper, zp = enclosure.lower, enclosure.upper, enclosure.zonotope
    n = lower.shape[1]
    mid, rad = (lower + upper) / 2, (upper - lower) / 2
    inv = np.where(rad > 0, 1.0 / np.where(rad > 0, rad, 1.0), 0.0)
    a = np.transpose(zp.generators[:, :n, :] * inv[:, :, None], (0, 2, 1))  # (B, m, n)
    centre = zp.centre - np.einsum("bmn,bn->bm", a, mid)
    error = np.abs(zp.generators[:, n:, :]).sum(axis=1)
    size = np.abs(zp.centre) + np.abs(zp.generators).sum(axis=1)
    lo, hi = widen(centre - error - 1e-9 * size, centre + error + 1e-9 * size)
    return LinearBounds(a, lo, a, hi)
