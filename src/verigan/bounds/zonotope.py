"""DeepZ zonotopes (Singh et al. 2018), the paper's bound method.

A zonotope is ``{c + G^T e : e in [-1, 1]^g}`` with centre ``c`` ``(B, n)`` and generators ``G`` ``(B, g, n)``.
Affine layers map it exactly. An unstable ReLU (``l < 0 < u``) is replaced by the minimal-area parallelogram
``y = λ x + μ ± μ`` with ``λ = u / (u - l)``, ``μ = -λ l / 2``: one new generator per unstable neuron.

The first ``n_in`` generators are the input box's own (``x = mid + rad * e[:n_in]``; inputs of zero width in
every box of a batch get none); the rest are error terms. Batched over boxes, the error terms are ragged: a
box has exactly one per unstable neuron so far (`_Errors`), so small boxes, with few unstable neurons, stay
cheap whatever else is in their batch.

A neuron dead in every box of the batch (pre-activation upper bound at most 0) outputs exactly 0, and so do
its column of every generator, its centre and its radii: the next layer's products skip those columns. On the
published network's sub-boxes most of the generator's neurons are dead in a box, and many in every box of a
batch (bench/README.md, "Figures behind the engine's defaults").

Generators may be float32 (``dtype``), where matrix products are faster; centres, bounds and everything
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
the float32 pass's deepest pre-activation bounds are a little looser than the float64 pass's (a few more
splits), for a faster pass (bench/README.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from verigan._typing import Array, IndexArray
from verigan.bounds.base import Bounds, Domain, Layers, triangle_slope


@dataclass(frozen=True)
class ZonotopePass:
    """Pre-activation bounds of the hidden layers, the output zonotope, and the output's interval bounds.

    Every pre-activation bound is intersected with interval arithmetic run alongside on the tightened
    bounds, so no bound here is looser than `Interval`'s (unless the pass skipped it: ``interval`` is then
    None). ``input_generators[k]`` ``(len(input_dims), B, n_k)`` holds the inputs' own generators in hidden
    layer ``k``'s pre-activations (signed, in the generators' type): the part of its radius owed to each input
    (what bisecting that input would halve; `input_shares`, `input_radius`).
    The first ``len(input_dims)`` generators are those of the inputs ``input_dims`` (inputs of zero width in
    every box have none); the rest are error terms. The output lies in ``centre + generators^T e`` widened by
    ``error`` ``(B, m)``, the rounding radius (see the module docstring).
    """

    preactivations: list[tuple[Array, Array]]
    centre: Array
    generators: Array
    interval: tuple[Array, Array] | None
    input_generators: list[Array]
    input_dims: IndexArray
    error: Array
    n_inputs: int

    def input_shares(self, k: int, box: Array, neuron: Array) -> Array:
        """``|input generators|`` of hidden layer ``k`` at the entries ``(box, neuron)``, ``(entries, n_in)``
        (float64; zero for inputs without a generator)."""
        out = np.zeros((box.size, self.n_inputs))
        out[:, self.input_dims] = np.abs(self.input_generators[k][:, box, neuron].T)
        return out

    @property
    def input_radius(self) -> list[Array]:
        """Per hidden layer ``(B, n_in, n_k)``: every entry of `input_shares` (dense, float64)."""
        dense = []
        for g in self.input_generators:
            full = np.zeros((g.shape[1], self.n_inputs, g.shape[2]))
            full[:, self.input_dims] = np.abs(np.swapaxes(g, 0, 1))
            dense.append(full)
        return dense

    def output_bounds(self) -> tuple[Array, Array]:
        radius = np.abs(self.generators).sum(axis=1, dtype=np.float64) + self.error
        lower, upper = self.centre - radius, self.centre + radius
        if self.interval is None:
            return lower, upper
        return np.maximum(lower, self.interval[0]), np.minimum(upper, self.interval[1])


@dataclass
class _Errors:
    """The error generators of a batch, ragged: each box has one per unstable neuron so far.

    ``rows`` ``(R, n)`` holds one block per ReLU layer so far, each block's rows grouped by box in box
    order; ``owner`` ``(R,)`` is the box of each row and ``blocks`` the ``(start, counts (B,))`` of each
    block. A box's rows are the concatenation of its share of every block.
    """

    rows: Array
    owner: Array
    blocks: list

    def add(self, rows: Array, owner: Array, counts: Array) -> None:
        self.blocks.append((self.rows.shape[0], counts))
        self.rows = np.concatenate([self.rows, rows]) if self.rows.shape[0] else rows
        self.owner = np.concatenate([self.owner, owner])

    def counts(self, batch: int) -> Array:
        """Error rows per box ``(B,)``."""
        return sum((c for _, c in self.blocks), np.zeros(batch, dtype=np.int64))

    def ranges(self):
        """``(start, stop, counts)`` of each block's rows."""
        starts = [start for start, _ in self.blocks] + [self.rows.shape[0]]
        return [(starts[j], starts[j + 1], counts) for j, (_, counts) in enumerate(self.blocks)]

    def abs_sum_into(self, total: Array) -> None:
        """Add each box's sum of ``|rows|`` to ``total`` ``(B, n)`` (in the rows' type)."""
        rows = self.rows.shape[0]
        if not rows:
            return
        # a 0/1 matrix in CSR form, one row per box, sums each box's rows: several times faster than
        # np.add.reduceat per block (and any summation order is covered by the rounding radius)
        indptr = np.zeros(total.shape[0] + 1, dtype=np.int32)
        np.cumsum(np.bincount(self.owner, minlength=total.shape[0]), out=indptr[1:])
        order = np.argsort(self.owner, kind="stable").astype(np.int32)
        gather = sp.csr_matrix((np.ones(rows, self.rows.dtype), order, indptr), (total.shape[0], rows), copy=False)
        total += gather @ np.abs(self.rows)

    def padded(self, n_in: int, inputs: Array) -> Array:
        """All generators as a dense ``(B, n_in + max rows, n)`` array, the input generators first."""
        _, batch, n = inputs.shape
        counts = self.counts(batch)
        out = np.zeros((batch, n_in + int(counts.max(initial=0)), n), dtype=inputs.dtype)
        out[:, :n_in] = np.swapaxes(inputs, 0, 1)
        before = np.zeros(batch, dtype=np.int64)
        for start, stop, block in self.ranges():
            owner = self.owner[start:stop]
            first = np.cumsum(block) - block  # each box's first row in the block
            slot = n_in + before[owner] + np.arange(stop - start) - first[owner]
            out[owner, slot] = self.rows[start:stop]
            before += block
        return out


def input_half_widths(lower: Array, upper: Array, dtype=np.float64) -> Array:
    """The input generators: the boxes' half-widths rounded up to ``dtype`` (so they cover the box), as float64."""
    half = (upper - lower) / 2
    up = half.astype(dtype)
    up = np.where(up < half, np.nextafter(up, dtype(np.inf)), up)
    return up.astype(np.float64)


def propagate_zonotope(
    layers: Layers, lower: Array, upper: Array, dtype=np.float64, interval: bool = True
) -> ZonotopePass:
    """DeepZ through every layer; hidden pre-activation bounds are kept for CROWN's backward pass.

    The input generators are stored generator-first, ``(n_in, B, n)``; the error generators are ragged
    (`_Errors`): each box has one row per unstable neuron so far, so a layer costs as many rows as the boxes
    use, not the batch's largest count for every box (a padded block costs more rows: bench/README.md). A
    ReLU's new error terms are kept as (value, neuron, box) triples and enter the
    next layer as rows of its weight matrix scaled by ``μ`` (a gather, not a product with a mostly-zero row).

    ``dtype`` is the generators' type: ``np.float64``, or ``np.float32``, whose products are faster (its
    rounding is accounted for in the bounds, see the module docstring; branch and bound uses it).
    ``interval=False`` skips the interval pass (`ZonotopePass.interval` is then None): on small boxes it
    rarely tightens a bound, and its two float64 products per layer cost as much as the zonotope's centre and
    rounding radius.
    """
    batch, n = lower.shape
    dims = np.flatnonzero((upper > lower).any(axis=0))
    half = input_half_widths(lower, upper, dtype)
    inputs = np.zeros((dims.size, batch, n), dtype=dtype)
    inputs[np.arange(dims.size), :, dims] = half[:, dims].T
    errors = _Errors(np.zeros((0, n), dtype=dtype), np.empty(0, dtype=np.int64), [])
    unit = float(np.finfo(dtype).eps) / 2
    cast = layers.single if dtype == np.float32 else layers
    centre, error, radius = (lower + upper) / 2, np.zeros_like(lower), half
    post_l, post_u = lower, upper
    pending = None
    preactivations, input_generators = [], []
    last = len(layers.weights) - 1
    for k in range(last + 1):
        w, b = layers.weights[k], layers.biases[k]
        m = w.shape[0]
        # only the previous layer's live neurons feed this one: the others are 0 in every box (and in every
        # generator, error and radius: their slope and offset are 0), so their columns are dropped
        live = slice(None) if k == 0 else np.flatnonzero(post_u.any(axis=0))
        wt, wt_single = layers.transposed[k][live], cast.transposed[k][live]
        # the zonotope's centre and the interval pass's centre in one product, their radii in another
        box_mid, box_rad = ([(post_l + post_u) / 2], [(post_u - post_l) / 2]) if interval else ([], [])
        centres = np.concatenate([centre, *box_mid])[:, live] @ wt + b
        radii = np.concatenate([error + _gamma(w.shape[1], unit) * radius, *box_rad])[:, live] @ np.abs(wt)
        centre, error = centres[:batch], radii[:batch]
        bounds = (centres[batch:] - radii[batch:], centres[batch:] + radii[batch:]) if interval else None
        inputs = (inputs.reshape(dims.size * batch, inputs.shape[-1])[:, live] @ wt_single).reshape(dims.size, batch, m)
        errors.rows = errors.rows[:, live] @ wt_single
        if pending is not None:
            mu, neuron, box, counts = pending
            errors.add(cast.transposed[k][neuron] * mu[:, None], box, counts)
        if k == last:
            break
        # a sum of g terms errs by at most γ_g of the true sum (g: the rows the box uses)
        used = dims.size + errors.counts(batch)
        total = np.abs(inputs).sum(axis=0)
        errors.abs_sum_into(total)
        radius = total.astype(np.float64) * (1 + 2 * _gamma(used, unit))[:, None]
        l, u = centre - radius - error, centre + radius + error
        if bounds is not None:  # the interval pass
            l, u = np.maximum(l, bounds[0]), np.minimum(u, bounds[1])
        preactivations.append((l, u))
        input_generators.append(inputs)
        centre, inputs, pending, error, radius = _relu(centre, inputs, errors, l, u, error, radius, unit)
        post_l, post_u = np.maximum(l, 0), np.maximum(u, 0)
    generators = errors.padded(dims.size, inputs)
    return ZonotopePass(preactivations, centre, generators, bounds, input_generators, dims, error, n)


def _gamma(n, unit: float):
    """Higham's ``γ`` for a product of ``n`` terms with unit roundoff ``unit``, with two more roundings to spare."""
    k = (n + 2) * unit
    return k / (1 - k)


def _relu(centre: Array, inputs: Array, errors: _Errors, l: Array, u: Array, error: Array, radius: Array, unit: float):
    """Apply DeepZ's ReLU to the generators (the error rows in place); return the new centre, the new input
    generators, the new error terms (value, neuron, box, count per box) or None, the rounding radius ``ε`` and
    the generators' radius ``ρ`` (see the module docstring)."""
    lam, mask = triangle_slope(l, u)
    unstable = mask > 0
    lam_g = lam.astype(inputs.dtype)
    lam = lam_g.astype(np.float64)
    mu = np.maximum(-lam * l, (1 - lam) * u) / 2 * mask  # the offset that makes the rounded slope sound
    centre = lam * centre + mu
    inputs = inputs * lam_g[None, :, :]
    errors.rows *= lam_g[errors.owner]
    radius = lam * radius + mu
    error = lam * error + 2 * unit * radius
    radius = radius * (1 + 2 * unit)
    box, neuron = np.nonzero(unstable)
    if not box.size:
        return centre, inputs, None, error, radius
    new = (mu[box, neuron].astype(inputs.dtype), neuron, box, unstable.sum(axis=1))
    return centre, inputs, new, error, radius


class Zonotope(Domain):
    """DeepZ: exact affine transformers, the area-optimal ReLU relaxation, new error terms per neuron."""

    def propagate(self, layers: Layers, lower: Array, upper: Array) -> Bounds:
        return Bounds(*propagate_zonotope(layers, lower, upper).output_bounds())
