"""DeepZ zonotopes (Singh et al. 2018), the paper's bound method.

A zonotope is ``{c + G^T e : e in [-1, 1]^g}`` with centre ``c`` ``(B, n)`` and generators ``G`` ``(B, g, n)``.
Affine layers map it exactly. An unstable ReLU (``l < 0 < u``) is replaced by the minimal-area parallelogram
``y = λ x + μ ± μ`` with ``λ = u / (u - l)``, ``μ = -λ l / 2``: one new generator per unstable neuron.

The first ``n_in`` generators are the input box's own (``x = mid + rad * e[:n_in]``; inputs of zero width in
every box of a batch get none); the rest are error terms. Batched over boxes, each box's new error terms are
packed into slots ``0..c_b - 1`` of the layer's block (``c_b`` its number of unstable neurons), so a layer adds
``max_b c_b`` generators, not one per neuron: small boxes have few unstable neurons and stay cheap. Where a
batch's boxes use far fewer rows than it holds, it is regrouped (`propagate_zonotope`).

Generators may be float32 (``dtype``), where matrix products run 2-3x faster; centres, bounds and everything
else are float64. Rounding is accounted for, not ignored: each box carries an error radius ``ε`` ``(B, n)``
(float64) such that the true set lies in ``{c + G^T e} + [-ε, ε]`` with ``G`` read as the exact values of its
entries. With ``ρ >= sum_r |G_r|`` the generators' radius and ``u`` their unit roundoff (``2^-24`` in float32):

* an affine layer maps ``ε`` to ``|W| (ε + γ ρ)``, ``γ = (n + 2) u / (1 - (n + 2) u)``, which covers the
  product ``G W^T`` (``|fl(G W^T) - G W^T| <= γ_n |G| |W^T|`` for any summation order, Higham Thm 3.5),
  rounding ``W`` to the generators' type, and the rounded error rows of the last ReLU;
* a ReLU with slope ``λ`` (rounded to the generators' type; any ``λ`` in [0, 1] is sound with the offset
  ``μ = max(-λ l, (1 - λ) u) / 2`` computed for it) maps ``ε`` to ``λ ε + 2 u (λ ρ + μ)``, which covers
  rounding ``λ G`` and ``μ``;
* the input box's own generators are its half-widths rounded up (`input_half_widths`): the zonotope starts
  from a box that covers the input box.

Float64 rounding (relative 1e-16) is covered by the outward margin every returned bound gets, as elsewhere.
The price is the worst-case ``γ``: ``|W| ε`` grows faster than the zonotope's own radius, whose rows cancel, so
on the published network's small sub-boxes the float32 pass's deepest pre-activation bounds are up to ~2 % of
their width looser than the float64 pass's (more splits: +0.2 % on 24 cells); the pass runs about 1.2x faster.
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
    bounds, so no bound here is looser than `Interval`'s. ``input_radius[k]`` ``(B, n_in, n_k)`` is the part of
    hidden layer ``k``'s radius owed to each input's own generator (what bisecting that input would halve).
    The first ``len(input_dims)`` generators are those of the inputs ``input_dims`` (inputs of zero width in
    every box have none); the rest are error terms. The output lies in ``centre + generators^T e`` widened by
    ``error`` ``(B, m)``, the rounding radius (see the module docstring).
    """

    preactivations: list[tuple[Array, Array]]
    centre: Array
    generators: Array
    interval: tuple[Array, Array]
    input_radius: list[Array]
    input_dims: Array
    error: Array

    def output_bounds(self) -> tuple[Array, Array]:
        radius = np.abs(self.generators).sum(axis=1, dtype=np.float64) + self.error
        return (
            np.maximum(self.centre - radius, self.interval[0]),
            np.minimum(self.centre + radius, self.interval[1]),
        )


REGROUP_BELOW = 0.6
"""A batch is split in two when its boxes use on average less than this share of its generator rows."""
MIN_GROUP = 16
"""No group smaller than this is split off."""


@dataclass
class _Batch:
    """A batch of zonotopes between layers.

    ``generators`` ``(g, B, n)`` holds the input block (``n_in`` rows), then one block of error rows per
    ReLU layer so far; ``blocks[j]`` ``(B,)`` counts the rows of block ``j`` each box uses (its first ones;
    the rest are zero), and the block is ``max(blocks[j])`` rows wide. ``pending`` = (slot values ``(w, B)``,
    neuron indices ``(w, B)``, slots used ``(B,)``) are the last ReLU's error terms, which enter the next layer
    as scaled rows of its weight matrix. ``error`` and ``radius`` ``(B, n)`` are the rounding radius ``ε`` and
    the generators' radius ``ρ`` of the module docstring, after the last ReLU.
    """

    centre: Array
    generators: Array
    blocks: list
    pending: tuple | None
    post_l: Array
    post_u: Array
    n_in: int
    error: Array
    radius: Array

    def rows_used(self) -> Array:
        used = _rows_in_blocks(self.n_in, self.blocks, self.centre.shape[0])
        return used if self.pending is None else used + self.pending[2]

    def subset(self, sel: Array) -> _Batch:
        """Boxes ``sel`` only, without the rows none of them uses."""
        rows, start, blocks = [np.arange(self.n_in)], self.n_in, []
        for counts in self.blocks:
            rows.append(start + np.arange(counts[sel].max()))
            start += counts.max()
            blocks.append(counts[sel])
        rows = np.concatenate(rows)
        pending = None
        if self.pending is not None:
            values, index, counts = self.pending
            w = counts[sel].max()
            pending = (values[:w][:, sel], index[:w][:, sel], counts[sel]) if w else None
        generators = self.generators[rows[:, None], sel[None, :]]
        return _Batch(
            self.centre[sel],
            generators,
            blocks,
            pending,
            self.post_l[sel],
            self.post_u[sel],
            self.n_in,
            self.error[sel],
            self.radius[sel],
        )


def _rows_in_blocks(n_in: int, blocks: list, batch: int) -> Array:
    """Generator rows each box uses ``(B,)``: its input rows and its share of every block."""
    return sum(blocks, np.full(batch, n_in))


def input_half_widths(lower: Array, upper: Array, dtype=np.float64) -> Array:
    """The input generators: the boxes' half-widths rounded up to ``dtype`` (so they cover the box), as float64."""
    half = (upper - lower) / 2
    up = half.astype(dtype)
    up = np.where(up < half, np.nextafter(up, dtype(np.inf)), up)
    return up.astype(np.float64)


def propagate_zonotope(layers: Layers, lower: Array, upper: Array, dtype=np.float64) -> ZonotopePass:
    """DeepZ through every layer; hidden pre-activation bounds are kept for CROWN's backward pass.

    Generators are stored generator-first, ``(g, B, n)``, so that each layer's block is contiguous. A ReLU's
    new error terms are kept as (slot value, neuron index) pairs and enter the next layer as rows of its
    weight matrix scaled by ``μ`` (a gather, not a product with a mostly-zero block). A layer costs as much as
    the batch has rows, so where boxes use far fewer rows than the batch holds, the batch is sorted by rows
    in use and split in two, and each part goes on with only its own rows (`REGROUP_BELOW`); the bounds are
    the same, as the rows dropped are zero.

    ``dtype`` is the generators' type: ``np.float64``, or ``np.float32``, whose products run 2-3x faster (its
    rounding is accounted for in the bounds, see the module docstring; branch and bound uses it).
    """
    batch, n = lower.shape
    dims = np.flatnonzero((upper > lower).any(axis=0))
    half = input_half_widths(lower, upper, dtype)
    generators = np.zeros((dims.size, batch, n), dtype=dtype)
    generators[np.arange(dims.size), :, dims] = half[:, dims].T
    state = _Batch((lower + upper) / 2, generators, [], None, lower, upper, dims.size, np.zeros_like(lower), half)
    preactivations, centre, generators, interval, radius, error = _propagate(layers, 0, state)
    if dims.size < n:  # zero-width inputs owe nothing
        full = [np.zeros((batch, n, r.shape[2])) for r in radius]
        for f, r in zip(full, radius, strict=True):
            f[:, dims] = r
        radius = full
    return ZonotopePass(preactivations, centre, np.swapaxes(generators, 0, 1), interval, radius, dims, error)


def _gamma(n, unit: float):
    """Higham's ``γ`` for a product of ``n`` terms with unit roundoff ``unit``, with two more roundings to spare."""
    k = (n + 2) * unit
    return k / (1 - k)


def _propagate(layers: Layers, first: int, state: _Batch):
    """Layers ``first..`` on a batch: pre-activation bounds, output centre, generators ``(g, B, m)``, interval,
    input radii and output rounding radius (as `ZonotopePass`)."""
    centre, generators, blocks, pending = state.centre, state.generators, list(state.blocks), state.pending
    post_l, post_u, error, radius = state.post_l, state.post_u, state.error, state.radius
    batch = centre.shape[0]
    preactivations, input_radius = [], []
    dtype = generators.dtype
    unit = float(np.finfo(dtype).eps) / 2
    cast = layers.single if dtype == np.float32 else layers
    last = len(layers.weights) - 1
    for k in range(first, last + 1):
        if k > first:
            state = _Batch(centre, generators, blocks, pending, post_l, post_u, state.n_in, error, radius)
            parts = _split(state)
            if parts is not None:
                parts = [(sel, _propagate(layers, k, state.subset(sel))) for sel in parts]
                return _join(preactivations, input_radius, parts, batch)
        w, b, w_abs = layers.weights[k], layers.biases[k], layers.abs_weights[k]
        m = w.shape[0]
        # the zonotope's centre and the interval pass's centre in one product, their radii in another
        centres = np.concatenate([centre, (post_l + post_u) / 2]) @ w.T + b
        radii = np.concatenate([error + _gamma(w.shape[1], unit) * radius, (post_u - post_l) / 2]) @ w_abs.T
        centre, error = centres[:batch], radii[:batch]
        interval = (centres[batch:] - radii[batch:], centres[batch:] + radii[batch:])
        g = generators.shape[0]
        extra = 0 if pending is None else pending[0].shape[0]
        out = np.empty((g + extra, batch, m), dtype=dtype)
        np.matmul(generators.reshape(g * batch, -1), cast.weights[k].T, out=out[:g].reshape(g * batch, m))
        if extra:
            mu, neuron, counts = pending
            np.multiply(cast.transposed[k][neuron], mu[:, :, None], out=out[g:])
            blocks.append(counts)
        generators = out
        if k == last:
            break
        # a sum of g terms errs by at most γ_g of the true sum (g: the rows the box uses, the rest are zero)
        used = _rows_in_blocks(state.n_in, blocks, batch)
        radius = np.abs(generators).sum(axis=0).astype(np.float64) * (1 + 2 * _gamma(used, unit))[:, None]
        l = np.maximum(centre - radius - error, interval[0])
        u = np.minimum(centre + radius + error, interval[1])
        preactivations.append((l, u))
        input_radius.append(np.abs(np.swapaxes(generators[: state.n_in], 0, 1), dtype=np.float64))
        centre, pending, error, radius = _relu(centre, generators, l, u, error, radius, unit)
        post_l, post_u = np.maximum(l, 0), np.maximum(u, 0)
    return preactivations, centre, generators, interval, input_radius, error


def _split(state: _Batch):
    """Two index sets (sorted by rows in use) when splitting pays, else None."""
    used = state.rows_used()
    batch = used.size
    rows = state.generators.shape[0] + (0 if state.pending is None else state.pending[0].shape[0])
    if batch < 2 * MIN_GROUP or used.mean() >= REGROUP_BELOW * rows:
        return None
    order = np.argsort(used, kind="stable")
    cut = np.arange(MIN_GROUP, batch - MIN_GROUP + 1)
    cost = cut * used[order][cut - 1] + (batch - cut) * used[order][-1]
    at = cut[np.argmin(cost)]
    return order[:at], order[at:]


def _join(head: list, head_radius: list, parts: list, batch: int):
    """Reassemble the parts' results in the batch's order, after the layers done on the whole batch."""

    def merged(pieces):
        out = np.empty((batch,) + pieces[0].shape[1:])
        for (sel, _), piece in zip(parts, pieces, strict=True):
            out[sel] = piece
        return out

    results = [r for _, r in parts]
    n_hidden = len(results[0][0])
    tail = [tuple(merged([r[0][j][i] for r in results]) for i in (0, 1)) for j in range(n_hidden)]
    centre = merged([r[1] for r in results])
    generators = np.zeros((max(r[2].shape[0] for r in results), batch, centre.shape[1]), dtype=results[0][2].dtype)
    for sel, r in parts:
        generators[: r[2].shape[0], sel] = r[2]
    interval = tuple(merged([r[3][i] for r in results]) for i in (0, 1))
    radius = [merged([r[4][j] for r in results]) for j in range(n_hidden)]
    error = merged([r[5] for r in results])
    return head + tail, centre, generators, interval, head_radius + radius, error


def _relu(centre: Array, generators: Array, l: Array, u: Array, error: Array, radius: Array, unit: float):
    """Apply DeepZ's ReLU in place on ``generators`` ``(g, B, n)``; return the new centre, error terms, rounding
    radius ``ε`` and generators' radius ``ρ`` (see the module docstring)."""
    unstable = (l < 0) & (u > 0)
    mask = unstable.astype(np.float64)
    lam = (u * mask) / ((u - l) * mask + (1 - mask)) + (l >= 0)  # arithmetic masks: faster than np.where
    lam_g = lam.astype(generators.dtype)
    lam = lam_g.astype(np.float64)
    mu = np.maximum(-lam * l, (1 - lam) * u) / 2 * mask  # the offset that makes the rounded slope sound
    centre = lam * centre + mu
    generators *= lam_g[None, :, :]
    radius = lam * radius + mu
    error = lam * error + 2 * unit * radius
    radius = radius * (1 + 2 * unit)
    counts = unstable.sum(axis=1)
    width = int(counts.max()) if counts.size else 0
    if not width:
        return centre, None, error, radius
    box, neuron = np.nonzero(unstable)
    slot = (np.cumsum(unstable, axis=1) - 1)[box, neuron]
    values = np.zeros((width, centre.shape[0]), dtype=generators.dtype)
    index = np.zeros((width, centre.shape[0]), dtype=np.int64)
    values[slot, box] = mu[box, neuron]
    index[slot, box] = neuron
    return centre, (values, index, counts), error, radius


class Zonotope(Domain):
    """DeepZ: exact affine transformers, the area-optimal ReLU relaxation, new error terms per neuron."""

    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        return Bounds(*propagate_zonotope(layers, lower, upper).output_bounds())
