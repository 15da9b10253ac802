"""Linear relaxation bounds (CROWN-style), the engine's default domain.

Intermediate bounds come from the cheaper DeepZ pass (`propagate_zonotope`), which keeps the correlations
between neurons that a forward linear pass loses. Then, for an objective ``c . f(x)``, CROWN's backward pass
replaces each hidden ReLU by a linear bound chosen by the sign of its back-propagated coefficient: the
triangle's upper line ``s (z - l)`` for positive coefficients, an adaptive lower line ``a z`` (``a`` in
{0, 1}, the smaller-area choice) for negative ones, and concretises the resulting linear function of ``x``
over the box. The returned bound is the better of the zonotope's and the backward pass's (never looser than
DeepZ); both are sound, so is their minimum.

The backward passes of `Enclosure` run on the network without the neurons dead in every box of the batch
(`Layers.restrict`): on those boxes it is the same function, and its products are several times smaller.

Soundness: relu(z) <= s (z - l) holds on [l, u], where the true z lies, and relu(z) >= a z holds for every z
when 0 <= a <= 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from verigan._typing import Array, BoolArray, IndexArray
from verigan.bounds._boxwise import objective_boxes
from verigan.bounds.base import Bounds, Domain, Layers, check_boxes, live_neurons, triangle_slope, widen
from verigan.bounds.zonotope import ZonotopePass, input_half_widths, propagate_zonotope
from verigan.networks.network import Network


@dataclass(frozen=True)
class Relaxation:
    """Per-neuron ReLU relaxation ``lower_slope z <= relu(z) <= upper_slope z + upper_offset``, ``(B, n)``."""

    upper_slope: Array
    upper_offset: Array
    lower_slope: Array


def relaxation(l: Array, u: Array) -> Relaxation:
    """The triangle upper line and the adaptive lower line for pre-activation bounds ``[l, u]``."""
    s, unstable = triangle_slope(l, u)
    t = -s * l * unstable
    a = (u >= -l) * unstable + (l >= 0)
    return Relaxation(s, t, a)


def _per_objective(x: Array, q: int) -> Array:
    """Per-box rows ``(B, n)`` repeated for ``q`` objectives each, ``(B * q, n)`` (a view when ``q == 1``)."""
    return x if q == 1 else np.repeat(x, q, axis=0)


@dataclass(frozen=True)
class _Rows:
    """The backward pass's inputs with one row per (box, objective), so every product is one matrix product."""

    q: int
    top: Array
    bounds: list
    relaxations: list
    unstable: list
    mid: Array
    rad: Array

    @classmethod
    def of(cls, preactivations, lower: Array, upper: Array, c: Array) -> _Rows:
        q = c.shape[1]
        bounds = [tuple(_per_objective(x, q) for x in lu) for lu in preactivations]
        return cls(
            q,
            c.reshape(c.shape[0] * q, -1),
            bounds,
            [relaxation(l, u) for l, u in bounds],
            [(l < 0) & (u > 0) for l, u in bounds],
            _per_objective((lower + upper) / 2, q),
            _per_objective((upper - lower) / 2, q),
        )

    def boxes(self, index: IndexArray) -> _Rows:
        """The rows of boxes ``index`` only."""
        i = (index[:, None] * self.q + np.arange(self.q)).ravel()
        return _Rows(
            self.q,
            self.top[i],
            [(l[i], u[i]) for l, u in self.bounds],
            [Relaxation(r.upper_slope[i], r.upper_offset[i], r.lower_slope[i]) for r in self.relaxations],
            [m[i] for m in self.unstable],
            self.mid[i],
            self.rad[i],
        )

    @cached_property
    def sparse(self) -> tuple[list, list, list, list]:
        """Per hidden layer: the 0/1 mask of active neurons ``(rows, n_k)``, the unstable entries ``(row, col)``
        and their upper lines' slopes and offsets (flat). Stable neurons pass a coefficient through or stop it;
        only the unstable ones (a few per layer on small boxes) need a relaxation."""
        where = [np.nonzero(m) for m in self.unstable]
        return (
            [(l >= 0).astype(l.dtype) for l, _ in self.bounds],
            where,
            [r.upper_slope[w] for r, w in zip(self.relaxations, where, strict=True)],
            [r.upper_offset[w] for r, w in zip(self.relaxations, where, strict=True)],
        )

    def recursion(self, layers: Layers, slopes: list):
        """CROWN's recursion with these lower slopes (dense, one ``(rows, n_k)`` per layer; only the unstable
        neurons' are read): the bound per row, the coefficients on each hidden layer's outputs, and the
        linear map on ``x``."""
        active, where, upper_slope, upper_offset = self.sparse
        flat = [x[w] for x, w in zip(slopes, where, strict=True)]
        return _recursion(layers, self.top, self.mid, self.rad, active, where, upper_slope, upper_offset, flat)

    def backward(self, layers: Layers, shares=None, lower_slopes=None):
        """`backward` on these rows (``lower_slopes`` one ``(rows, n_k)`` array per layer; ``shares(k, box,
        neuron)`` each input's part of a neuron's radius, e.g. `ZonotopePass.input_shares`)."""
        batch, q = self.top.shape[0] // self.q, self.q
        n = self.mid.shape[1]
        if lower_slopes is None:
            slopes = [r.lower_slope for r in self.relaxations]
        else:  # only the unstable neurons' slopes are read
            slopes = [t.reshape(m.shape) for t, m in zip(lower_slopes, self.unstable, strict=True)]
        bound, tape, lam = self.recursion(layers, slopes)
        bound, lam = bound.reshape(batch, q), lam.reshape(batch, q, n)
        if shares is None:
            return bound, lam
        _, where, _, upper_offset = self.sparse
        attribution = np.zeros((batch * q, n))
        for k, lam_k in enumerate(tape):
            (l, u), (row, col) = self.bounds[k], where[k]
            x, a, lo, hi = lam_k[row, col], slopes[k][row, col], l[row, col], u[row, col]
            # worst errors on [l, u]: the upper line's offset; the lower line a z misses relu by max((1-a) u, -a l)
            error = np.maximum(x, 0) * upper_offset[k] - np.minimum(x, 0) * np.maximum((1 - a) * hi, -a * lo)
            part = shares(k, row // q, col)  # (entries, n): each input's share of the neuron's radius
            share = part / np.maximum(part.sum(axis=1, keepdims=True), 1e-300)
            for d in range(n):
                attribution[:, d] += np.bincount(row, error * share[:, d], batch * q)
        return bound, lam, attribution.reshape(batch, q, n)

    def search_slopes(self, layers: Layers, steps: int, start: Array | None = None) -> list[Array]:
        """The best lower slopes projected Adam finds in ``steps`` steps, in float32, per layer ``(rows, n_k)``
        (as float64, in [0, 1]; not compared with CROWN's adaptive ones, which callers do in float64).

        The search starts from DeepZ's slopes ``u / (u - l)``, or from ``start`` ``(rows, sum n_k)`` (slopes in
        [0, 1] for every hidden neuron, e.g. those found for a parent box) on the unstable neurons. Only the
        unstable neurons have a slope to search (a few of each layer's on small boxes), so the search keeps
        them as flat lists (``where``) and passes stable neurons through as a 0/1 mask: the dense passes per
        layer and step are the two matrix products and one mask.
        """
        f32, single = np.float32, layers.single
        top, mid, rad = self.top.astype(f32), self.mid.astype(f32), self.rad.astype(f32)
        active, where, upper_slope, upper_offset = self.sparse
        active, upper_slope, upper_offset = (
            [x.astype(f32) for x in part] for part in (active, upper_slope, upper_offset)
        )
        if start is None:
            slopes = [x.copy() for x in upper_slope]
        else:
            parts = np.split(start, np.cumsum([a.shape[1] for a in active])[:-1], axis=1)
            slopes = [x[w].astype(f32) for x, w in zip(parts, where, strict=True)]
        # every layer's slopes in one flat vector (``slopes`` are views into it), so Adam runs once per step
        edges = np.cumsum([0] + [x.size for x in slopes])
        flat = np.concatenate(slopes) if slopes else np.zeros(0, dtype=f32)
        slopes = [flat[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]
        owner = np.concatenate([w[0] for w in where]) if where else np.zeros(0, dtype=int)
        g_slope = np.zeros_like(flat)
        first, second = np.zeros_like(flat), np.zeros_like(flat)
        for step in range(steps + 1):
            bound, tape, lam = _recursion(single, top, mid, rad, active, where, upper_slope, upper_offset, slopes)
            if step == 0:
                best, best_bound = flat.copy(), bound
            better = bound < best_bound
            best_bound = np.where(better, bound, best_bound)
            best = np.where(better[owner], flat, best)
            if step == steps:
                break
            # reverse: d bound / d slopes, from the input side up (stable neurons have no slope)
            grad = mid + np.sign(lam) * rad
            for k in range(len(slopes)):
                row, col = where[k]
                g_pre = grad @ single.transposed[k] + single.biases[k]
                g, x = g_pre[row, col], tape[k][row, col]
                positive = x > 0
                grad = g_pre * active[k]
                grad[row, col] = np.where(positive, g * upper_slope[k] + upper_offset[k], g * slopes[k])
                g_slope[edges[k] : edges[k + 1]] = np.where(positive, 0, g * x)
            first = 0.9 * first + 0.1 * g_slope
            second = 0.999 * second + 0.001 * g_slope**2
            m_hat = first / (1 - 0.9 ** (step + 1))
            v_hat = second / (1 - 0.999 ** (step + 1))
            np.clip(flat - ALPHA_RATE * m_hat / (np.sqrt(v_hat) + 1e-12), 0.0, 1.0, out=flat)
        per_layer = [best[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)]
        found = []
        for r, w, b in zip(self.relaxations, where, per_layer, strict=True):
            dense = r.lower_slope.copy()
            dense[w] = np.clip(b.astype(np.float64), 0.0, 1.0)
            found.append(dense)
        return found


def _recursion(layers: Layers, top, mid, rad, active, where, upper_slope, upper_offset, slopes):
    """CROWN's recursion on rows ``top`` ``(rows, m)`` over boxes ``mid ± rad``, in the arrays' type: stable
    neurons pass a coefficient through or stop it (``active``), the unstable entries ``where`` take the upper
    line where their coefficient is positive and the lower line of slope ``slopes`` (flat, per layer) where
    it is negative. Returns the bound per row, the coefficients on each hidden layer's outputs, and the
    linear map on ``x``."""
    # matrix-vector products by einsum, not BLAS: OpenBLAS's gemv on vectors of odd length (a restricted
    # layer's biases) now and then raises a spurious "invalid value" flag, though its result is right
    constant = np.einsum("rm,m->r", top, layers.biases[-1])
    lam = top @ layers.weights[-1]
    tape = [None] * len(slopes)
    rows, lifted = [], []
    for k in range(len(slopes) - 1, -1, -1):
        tape[k] = lam
        row, col = where[k]
        x = lam[row, col]
        out = lam * active[k]
        out[row, col] = np.where(x > 0, x * upper_slope[k], x * slopes[k])
        rows.append(row)
        lifted.append(np.maximum(x, 0) * upper_offset[k])
        constant = constant + np.einsum("rn,n->r", out, layers.biases[k])
        lam = out @ layers.weights[k]
    if rows:  # the upper lines' offsets, summed per row once
        constant = constant + np.bincount(np.concatenate(rows), np.concatenate(lifted), top.shape[0]).astype(top.dtype)
    return constant + (lam * mid).sum(axis=1) + (np.abs(lam) * rad).sum(axis=1), tape, lam


def backward(
    layers: Layers, preactivations, lower: Array, upper: Array, c: Array, input_radius=None, lower_slopes=None
):
    """CROWN backward bounds: upper bounds of ``c[:, q] . f(x)`` for ``q`` objectives at once.

    Arguments:
        preactivations: ``(l, u)`` of every hidden layer, each ``(B, n_k)``.
        lower, upper: boxes ``(B, n)``.
        c: objective coefficients ``(B, q, m)``.
        input_radius: optional, per hidden layer ``(B, n, n_k)`` (`ZonotopePass.input_radius`): then also
            the relaxation error apportioned to the inputs.
        lower_slopes: optional, per hidden layer ``(B, q, n_k)`` in [0, 1]: the lower lines' slopes of the
            unstable neurons (default: the adaptive choice of `relaxation`); any such slopes are sound.

    Returns:
        ``(bound (B, q), coefficients (B, q, n))``, no margin; coefficients are the linear map on ``x``. With
        ``input_radius``, a third array ``(B, q, n)``: each unstable neuron's worst-case relaxation error in
        the bound, shared among the inputs in proportion to their generators' part of its radius (a
        branching score: bisecting an input shrinks its part).
    """
    shares = None if input_radius is None else (lambda k, box, neuron: input_radius[k][box, :, neuron])
    return _Rows.of(preactivations, lower, upper, c).backward(layers, shares, lower_slopes)


ALPHA_STEPS = 4
"""Projected Adam steps on the lower slopes per bound (α-CROWN) by default; 0 keeps CROWN's adaptive slopes.
Branch and bound starts each sub-box's search from its parent's slopes: 4 warm steps measured as tight as 5
cold ones on the published network, for less work (bench/README.md)."""
ALPHA_RATE = 0.2
"""Adam's step length on the slopes (they live in [0, 1])."""


def optimized_slopes(
    layers: Layers, preactivations, lower: Array, upper: Array, c: Array, steps: int = ALPHA_STEPS
) -> list[Array]:
    """Lower slopes in [0, 1] that tighten `backward`'s bound (α-CROWN, Xu et al. 2021), ``(B, q, n_k)`` per layer.

    With the intermediate bounds fixed, the bound is a piecewise-linear function of the slopes, and its
    gradient is one more pass through the layers. Projected Adam from the slopes ``u / (u - l)`` (DeepZ's), in
    float32: every slope in [0, 1] is sound, so the search need not be exact, and float32 products are faster. The
    best slopes seen are then compared in float64 with CROWN's adaptive ones and kept only where they are
    tighter, so the bound is never looser than CROWN's.
    """
    batch, q, _ = c.shape
    rows = _Rows.of(preactivations, lower, upper, c)
    tuned = rows.search_slopes(layers, steps)
    adaptive = [r.lower_slope for r in rows.relaxations]
    worse = np.flatnonzero(rows.recursion(layers, tuned)[0] >= rows.recursion(layers, adaptive)[0])
    for t, a in zip(tuned, adaptive, strict=True):
        t[worse] = a[worse]
    return [x.reshape(batch, q, -1) for x in tuned]


def _zonotope_objective(zp: ZonotopePass, c: Array) -> Array:
    """Upper bound of ``c[:, q] . y`` over the output zonotope (and its rounding radius), ``(B, q)``."""
    projected = zp.generators @ np.swapaxes(c, 1, 2)  # (B, g, q)
    rounding = np.einsum("bm,bqm->bq", zp.error, np.abs(c))
    return np.einsum("bm,bqm->bq", zp.centre, c) + np.abs(projected).sum(axis=1) + rounding


def gradient_bound(layers: Layers, preactivations, c: Array) -> Array:
    """Upper bound of ``|d(c . f)/dx|`` over the box, per input, ``(B, n)`` (ReluVal's interval gradient), in
    the type of ``layers`` (branch and bound passes `Layers.single`: the bound only scores inputs for branching).

    A ReLU's derivative lies in [0, 1] where the neuron may be active and is 0 where it is inactive.
    """
    g = np.abs(c).astype(layers.abs_weights[-1].dtype) @ layers.abs_weights[-1]
    for k in range(len(layers.weights) - 2, -1, -1):
        g = (g * (preactivations[k][1] > 0)) @ layers.abs_weights[k]
    return g


@dataclass(frozen=True)
class ObjectiveBound:
    """An upper bound of ``c . f`` per box, with what branch and bound needs to branch and to search.

    ``bound`` ``(B,)``; ``gradient`` ``(B, n)`` bounds ``|d(c . f)/dx|`` on the box (None when not asked
    for); ``direction`` ``(B, n)``
    is CROWN's linear map on ``x`` (its sign points to the corner that maximises the linear bound);
    ``attribution`` ``(B, n)`` the relaxation error of the bound apportioned to the inputs (see `backward`);
    ``slopes`` ``(B, sum n_k)`` the best lower slopes the search found, per hidden neuron (CROWN's adaptive
    ones where it did not run), in 1/255 (uint8: a slope needs no precision, any value in [0, 1] is sound): a
    warm start for sub-boxes (``start`` of `objective_upper`). ``direction . x +
    offset`` bounds ``c . f(x)`` on the whole box (CROWN's linear bound, margin included), so it bounds every
    sub-box too. ``gradient`` is zero for boxes whose bound is at most ``above``, and ``attribution`` for boxes
    whose CROWN bound (before the slope search) is (see `objective_upper`): branch and bound prunes those boxes
    and never reads their scores. ``live`` ``(B, sum n_k)`` marks the hidden neurons whose pre-activation upper
    bound is positive on the box: the others are dead on it and on every sub-box (``candidates`` of
    `objective_upper`). ``values`` ``(B, 2)``: ``c . f`` (float64) at each box's centre and at the corner that
    maximises the linear bound (``upper`` where ``direction >= 0``, else ``lower``): concrete candidates for
    branch and bound.
    """

    bound: Array
    gradient: Array | None
    direction: Array
    attribution: Array
    slopes: Array
    offset: Array
    live: BoolArray
    values: Array


def objective_upper(
    layers: Layers,
    lower: Array,
    upper: Array,
    c: Array,
    alpha_steps: int = ALPHA_STEPS,
    above=None,
    gradient: bool = True,
    start=None,
    candidates=None,
) -> ObjectiveBound:
    """Sound upper bound of ``c . f(x)`` over each box, and a bound on the objective's input gradient.

    Arguments:
        layers: the fused network.
        lower, upper: boxes ``(B, n)`` (already inside the network's domain).
        c: objective coefficients ``(B, m)`` (e.g. +1 to maximise, -1 to minimise a single output).
        alpha_steps: steps of `optimized_slopes` for the backward pass (0: CROWN's adaptive slopes).
        above: optional ``(B,)``: optimise slopes only where CROWN's bound exceeds it, and compute the branching
            scores (``gradient``, ``attribution``) only where the bound does (branch and bound passes the value a
            box must beat to stay open; below it, a tighter bound or a score changes nothing).
        gradient: also bound the objective's input gradient (`gradient_bound`; smear and mixed branching use it).
        start: optional ``(B, sum n_k)`` lower slopes to start the slope search from (α-CROWN's warm start:
            the slopes found for each box's parent, `ObjectiveBound.slopes`, uint8 in 1/255; numbers in
            [0, 1] are rounded to that).
        candidates: optional ``(B, sum n_k)`` 0/1: per box, the hidden neurons that may be live on it, e.g.
            `ObjectiveBound.live` of a box that contains it. The others must be dead on it (pre-activation at
            most 0 everywhere on the box): every pass on that box then skips them. The bounds are never
            looser (sometimes tighter: a box's own DeepZ pass may fail to prove dead a neuron its parent's did).

    Returns:
        `ObjectiveBound`: the better of the DeepZ and CROWN bounds, widened by the rounding margin;
        ``gradient * width`` is ReluVal's smear and ``attribution`` the relaxation error per input, the two
        sensitivities branch and bound can branch on.

    The boxes run one by one in a compiled kernel (`verigan.bounds._boxwise`), each on its own live neurons:
    DeepZ with float32 generators (sound: its rounding is accounted for) and without the interval pass, then
    CROWN's backward pass and the slope search as `Enclosure.objective_upper` (the numpy reference: the same
    bounds up to the float32 search's summation order).
    """
    if start is not None and start.dtype != np.uint8:  # slopes given as numbers in [0, 1]
        start = np.rint(np.clip(start, 0, 1) * 255).astype(np.uint8)
    crown, zono, lam, attribution, slopes, live, g, values = objective_boxes(
        layers, lower, upper, c, alpha_steps, ALPHA_RATE, above, gradient, start, candidates
    )
    bound = widen(np.minimum(crown, zono), np.minimum(crown, zono))[1]
    offset = crown - (lam * (lower + upper) / 2).sum(axis=1) - (np.abs(lam) * (upper - lower) / 2).sum(axis=1)
    return ObjectiveBound(bound, g, lam, attribution, slopes, widen(offset, offset)[1], live, values)


def _evaluate(layers: Layers, x: Array, c: Array) -> Array:
    """``c . f(x)`` at points ``x`` ``(B, n)``, objectives ``c`` ``(B, m)``, float64."""
    h = x
    for k in range(len(layers.weights) - 1):
        h = np.maximum(h @ layers.transposed[k] + layers.biases[k], 0)
    return ((h @ layers.transposed[-1] + layers.biases[-1]) * c).sum(axis=1)


def _scatter(values: np.ndarray, flat: IndexArray, width: int) -> np.ndarray:
    """Rows ``(B, len(flat))`` of the neurons at ``flat`` as rows of every hidden neuron, zero elsewhere."""
    out = np.zeros((values.shape[0], width), dtype=values.dtype)
    out[:, flat] = values
    return out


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

    def objective_upper(
        self, c: Array, alpha_steps: int = ALPHA_STEPS, above=None, gradient: bool = True, start=None
    ) -> ObjectiveBound:
        """`objective_upper` for objectives ``c`` ``(B, m)`` on this pass's boxes (``above``, ``gradient``,
        ``start``: see there)."""
        bound, lam, attribution, slopes, offset, kept = self._objective(c, alpha_steps, True, above, start)
        g = None
        if gradient:
            g = np.zeros_like(lam)
            live = self._live
            g[kept] = gradient_bound(live.layers.single, [(l[kept], u[kept]) for l, u in live.preactivations], c[kept])
        active = [u > 0 for _, u in self.zonotope.preactivations]
        active_rows = np.concatenate(active, axis=1) if active else np.zeros((lam.shape[0], 0), dtype=bool)
        corner = np.where(lam >= 0, self.upper, self.lower)
        values = np.stack([_evaluate(self.layers, x, c) for x in ((self.lower + self.upper) / 2, corner)], axis=1)
        return ObjectiveBound(bound, g, lam, attribution, slopes, offset, active_rows, values)

    @cached_property
    def _live(self) -> _Live:
        """The network without the neurons dead in every box of the batch, for the backward passes."""
        zp = self.zonotope
        live = live_neurons(zp.preactivations)
        return _Live(
            live,
            self.layers.restrict(live),
            [(l[:, i], u[:, i]) for (l, u), i in zip(zp.preactivations, live, strict=True)],
            self.layers.positions(live),
            self.layers.hidden_width,
        )

    def objective_bound(self, c: Array, alpha_steps: int = ALPHA_STEPS) -> Array:
        """The sound upper bound of `objective_upper` alone, ``(B,)`` (no gradient bound is computed)."""
        return self._objective(c, alpha_steps)[0]

    def _objective(self, c: Array, alpha_steps: int, attribute: bool = False, above=None, start=None):
        """(bound ``(B,)``, CROWN's map on ``x`` ``(B, n)``, attribution ``(B, n)``, lower slopes
        ``(B, sum n_k)``, offset ``(B,)`` of the linear bound, indices of the boxes whose bound exceeds
        ``above``) for objectives ``c``; the last four only with ``attribute`` (None otherwise).

        Slopes are optimised only for boxes whose CROWN bound exceeds ``above`` ``(B,)`` (all when None),
        starting from ``start`` when given; attribution is computed only for those boxes too (zero elsewhere:
        branch and bound prunes them, their scores are never read).
        """
        lower, upper, zp, live = self.lower, self.upper, self.zonotope, self._live
        layers = live.layers
        c = c[:, None, :]
        rows = _Rows.of(live.preactivations, lower, upper, c)
        shares = None
        if attribute:
            shares = lambda k, box, neuron: zp.input_shares(k, box, live.neurons[k][neuron])  # noqa: E731
        tune = bool(alpha_steps and rows.relaxations)
        crown, lam, *first = rows.backward(layers, None if tune else shares)
        slopes = None  # what branch and bound hands to sub-boxes; `objective_bound` needs only the bound
        attribution = None
        if attribute:
            slopes = np.concatenate([r.lower_slope for r in rows.relaxations] or [np.zeros((c.shape[0], 0))], 1)
            attribution = np.zeros(lower.shape) if tune else first[0][:, 0]
        todo = np.arange(c.shape[0]) if above is None else np.flatnonzero(crown[:, 0] > above)
        if tune and todo.size:
            part = rows if todo.size == c.shape[0] else rows.boxes(todo)
            first = None if start is None else start[todo][:, live.flat] / 255
            tuned_slopes = part.search_slopes(layers, alpha_steps, first)
            tuned = part.backward(layers, _subset(shares, todo), tuned_slopes)
            better = tuned[0][:, 0] < crown[todo, 0]  # float64: never looser than CROWN's adaptive slopes
            crown[todo[better]], lam[todo[better]] = tuned[0][better], tuned[1][better]
            if attribution is not None and slopes is not None:  # attribute
                attribution[todo[better]] = tuned[2][better, 0]
                slopes[todo] = np.concatenate(tuned_slopes, axis=1)
            adaptive = todo[~better]  # their bound is CROWN's: so is their attribution
            if attribution is not None and adaptive.size:  # attribute
                attribution[adaptive] = rows.boxes(adaptive).backward(layers, _subset(shares, adaptive))[2][:, 0]
        bound = np.minimum(crown[:, 0], _zonotope_objective(zp, c)[:, 0])
        if zp.interval is not None:
            low, high = zp.interval
            interval = (c[:, 0] * (low + high) / 2).sum(axis=1) + (np.abs(c[:, 0]) * (high - low) / 2).sum(axis=1)
            bound = np.minimum(bound, interval)
        lam = lam[:, 0, :]
        if slopes is None:  # not attribute
            return widen(bound, bound)[1], lam, None, None, None, None
        offset = crown[:, 0] - (lam * (lower + upper) / 2).sum(axis=1) - (np.abs(lam) * (upper - lower) / 2).sum(axis=1)
        bound = widen(bound, bound)[1]
        kept = np.arange(c.shape[0]) if above is None else np.flatnonzero(bound > above)
        # a dead neuron's lower slope is 0, as CROWN's adaptive one; handed on in 1/255 (`ObjectiveBound.slopes`)
        every = _scatter(np.rint(slopes * 255).astype(np.uint8), live.flat, live.width)
        return bound, lam, attribution, every, widen(offset, offset)[1], kept


@dataclass(frozen=True)
class _Live:
    """`Enclosure._live`: the live neurons per hidden layer, the network restricted to them (`Layers.restrict`),
    their pre-activation bounds, their positions ``flat`` in a row of every hidden neuron (a slope row of
    width ``width``)."""

    neurons: list
    layers: Layers
    preactivations: list
    flat: IndexArray
    width: int


def _subset(shares, index: IndexArray):
    """``shares`` (see `_Rows.backward`) of the boxes ``index`` only."""
    return None if shares is None else (lambda k, box, neuron: shares(k, index[box], neuron))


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
    mid = (lower + upper) / 2
    rad = input_half_widths(lower, upper, zp.generators.dtype.type)  # the input generators: x = mid + rad e
    inv = np.where(rad > 0, 1.0 / np.where(rad > 0, rad, 1.0), 0.0)
    dims, k = zp.input_dims, zp.input_dims.size
    a = np.zeros((lower.shape[0], zp.centre.shape[1], n))  # (B, m, n); inputs without a generator are constant
    a[:, :, dims] = np.transpose(zp.generators[:, :k, :] * inv[:, dims, None], (0, 2, 1))
    centre = zp.centre - np.einsum("bmn,bn->bm", a, mid)
    error = np.abs(zp.generators[:, k:, :]).sum(axis=1, dtype=np.float64) + zp.error
    size = np.abs(zp.centre) + np.abs(zp.generators).sum(axis=1, dtype=np.float64)
    lo, hi = widen(centre - error - 1e-9 * size, centre + error + 1e-9 * size)
    return LinearBounds(a, lo, a, hi)
