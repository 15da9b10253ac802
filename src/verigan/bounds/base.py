"""The contract of a bound domain (the entry point `output_bounds` is in `verigan.bounds.output`).

A domain takes a ReLU network (already fused: no input or output transform, see `Network.fused`) and a batch
of input boxes ``lower, upper`` of shape ``(B, n)``, and returns elementwise output bounds of shape ``(B, m)``
that contain ``f(x)`` for every ``x`` in each box. Domains differ only in tightness and cost:

* `Interval` — interval arithmetic (IBP), the cheap baseline;
* `Zonotope` — DeepZ zonotopes, the paper's method;
* `Linear` — CROWN-style linear relaxation bounds (forward symbolic bounds for the hidden layers, then a
  backward pass on the objective), never looser than `Interval` on the same box.

Everything is float64. Rounding is covered by an outward margin (`ROUNDING_MARGIN`) applied to every returned
bound: float64 sums of a few hundred terms err by ~1e-13 relative, far inside it; this is engineering
soundness, not directed rounding.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from verigan._errors import InputError
from verigan._typing import Array, IndexArray
from verigan.networks.network import Network

ROUNDING_MARGIN = 1e-9
"""Outward margin, relative to ``1 + |bound|``, added to every bound to cover float64 rounding."""


@dataclass(frozen=True)
class Bounds:
    """Elementwise output bounds: ``lower <= f(x) <= upper`` for every ``x`` in each box, shape ``(B, m)``."""

    lower: Array
    upper: Array


@dataclass(frozen=True)
class Layers:
    """The affine layers of a fused network, as the domains consume them (ReLU after all but the last)."""

    weights: tuple[Array, ...]
    biases: tuple[Array, ...]
    abs_weights: tuple[Array, ...]
    transposed: tuple[Array, ...]

    @classmethod
    def of(cls, network: Network) -> Layers:
        fused = network.fused() if network.has_transforms else network
        return cls(
            fused.weights,
            fused.biases,
            tuple(np.abs(w) for w in fused.weights),
            tuple(np.ascontiguousarray(w.T) for w in fused.weights),
        )

    @cached_property
    def single(self) -> Layers:
        """The same layers in float32, for float32 products: the slope search (whose result is re-checked in
        float64) and DeepZ's float32 generators (whose rounding the pass accounts for)."""
        # float32 arrays where the type says float64 (`Array`): the one place `Layers` holds single precision
        return Layers(
            *(  # type: ignore[arg-type]
                tuple(a.astype(np.float32) for a in part)
                for part in (self.weights, self.biases, self.abs_weights, self.transposed)
            )
        )

    @cached_property
    def packed(self) -> tuple:
        """What the compiled kernel (`verigan.bounds._boxwise`) takes: each hidden layer's first position in a
        row of every hidden neuron, then the transposed weights and the biases as tuples of C-contiguous
        writable arrays."""

        def arrays(xs):
            return tuple(np.require(a, requirements=["C", "W"]) for a in xs)

        offsets = np.cumsum([0, *(w.shape[0] for w in self.weights[:-1])]).astype(np.int64)
        return offsets, arrays(self.transposed), arrays(self.biases)

    @property
    def n_inputs(self) -> int:
        return self.weights[0].shape[1]

    @property
    def n_outputs(self) -> int:
        return self.weights[-1].shape[0]

    @property
    def hidden_width(self) -> int:
        """The number of hidden neurons, all layers together (the width of a row of per-neuron values)."""
        return int(sum(w.shape[0] for w in self.weights[:-1]))

    def positions(self, live: list[IndexArray]) -> IndexArray:
        """Where the hidden neurons ``live`` (one index array per hidden layer) sit in a row of every hidden
        neuron (layer by layer)."""
        starts = np.cumsum([0] + [w.shape[0] for w in self.weights[:-1]])[:-1]
        return np.concatenate([start + i for start, i in zip(starts, live, strict=True)] or [np.zeros(0, dtype=int)])

    def split(self, row: Array) -> list[IndexArray]:
        """The per-layer index arrays of the hidden neurons marked in ``row`` ``(hidden_width,)`` (0/1)."""
        edges = np.cumsum([w.shape[0] for w in self.weights[:-1]])
        return [np.flatnonzero(part) for part in np.split(row, edges)[:-1]]

    def restrict(self, live: list[IndexArray]) -> Layers:
        """The network without the hidden neurons outside ``live`` (one index array per hidden layer).

        On boxes where every dropped neuron is dead (its pre-activation upper bound at most 0, so its output
        is exactly 0) this network is the same function, with smaller products: on the published network's
        sub-boxes most generator neurons are dead (`live_neurons`).
        """
        rows = [*live, np.arange(self.n_outputs)]
        cols = [np.arange(self.n_inputs), *live]
        weights = tuple(w[np.ix_(r, c)] for w, r, c in zip(self.weights, rows, cols, strict=True))
        return Layers(
            weights,
            tuple(b[r] for b, r in zip(self.biases, rows, strict=True)),
            tuple(np.abs(w) for w in weights),
            tuple(np.ascontiguousarray(w.T) for w in weights),
        )


def live_neurons(preactivations) -> list[IndexArray]:
    """Per hidden layer, the neurons whose pre-activation upper bound is positive in some box of the batch;
    the others output exactly 0 on every box (`Layers.restrict` drops them)."""
    return [np.flatnonzero((u > 0).any(axis=0)) for _, u in preactivations]


class Domain(ABC):
    """A sound abstract domain for ReLU networks over batches of input boxes."""

    @abstractmethod
    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        """Sound output bounds ``(B, m)`` over the boxes ``lower, upper`` ``(B, n)``; no margin applied."""


def triangle_slope(l: Array, u: Array) -> tuple[Array, Array]:
    """The slope of a ReLU's triangle upper line on pre-activation bounds ``[l, u]``: ``u / (u - l)`` where
    the neuron is unstable (``l < 0 < u``), 1 where it is active, 0 where inactive; and the unstable mask
    (0/1, in the bounds' type). DeepZ's ReLU slope ``λ`` is the same number."""
    unstable = ((l < 0) & (u > 0)).astype(l.dtype)
    # arithmetic on 0/1 masks, not np.where: several times faster on these arrays, and exactly the same values
    return (u * unstable) / ((u - l) * unstable + (1 - unstable)) + (l >= 0), unstable


def widen(lower: Array, upper: Array) -> tuple[Array, Array]:
    """Apply the outward rounding margin to computed bounds."""
    return (
        lower - ROUNDING_MARGIN * (1.0 + np.abs(lower)),
        upper + ROUNDING_MARGIN * (1.0 + np.abs(upper)),
    )


def check_boxes(network: Network, lower, upper) -> tuple[Array, Array]:
    """Validate a batch of boxes against the network and intersect them with its domain."""
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if lower.shape != upper.shape or lower.ndim != 2 or lower.shape[1] != network.n_inputs:
        raise InputError(
            f"boxes must be (B, {network.n_inputs}) lower and upper arrays, got {lower.shape} and {upper.shape}"
        )
    if not (np.isfinite(lower).all() and np.isfinite(upper).all()):
        raise InputError("boxes must be finite")
    if np.any(lower > upper):
        raise InputError("boxes must have lower <= upper")
    return network.restrict_box(lower, upper)


def similar_sizes(lower: Array, upper: Array, size: int, scale: Array | None = None) -> list:
    """Index arrays of at most ``size`` boxes each, boxes sorted by log-volume (widths relative to ``scale``
    ``(B, n)`` when given): a batched bound call costs as much as its box with the most unstable neurons, so
    calls of similar boxes waste less."""
    width = np.maximum(upper - lower, 1e-300)
    volume = np.log(width if scale is None else width / scale).sum(axis=1)
    order = np.argsort(volume, kind="stable")
    return [order[s : s + size] for s in range(0, order.size, size)]
