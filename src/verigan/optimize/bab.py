"""Batched branch and bound ("priority optimisation"): certified maxima of ``c . f(x)`` over input boxes.

Many independent problems (e.g. cells x {min, max}) run through one loop so that every bound call sees a full
batch. Each problem keeps a pool of open sub-boxes with sound upper bounds; each round, every active problem
bisects its most promising sub-box (highest bound; ``splits_per_round`` of them) along a dimension chosen by
the branching rule, bounds the children in one batched call, and raises its best attained value with
concrete evaluations (box centres and the corner that maximises the backward linear bound). Sub-boxes that
cannot beat the best value by more than ``tol`` are pruned, but their bounds are remembered, so the certified
bound is always

    bound = max(best value, open sub-box bounds, pruned sub-box bounds)

and ``converged`` means ``bound - value <= tol``, never otherwise. A problem stops when converged, when it has
spent ``max_splits`` bisections, or when its pool is empty.

What a sub-box learnt is handed to its children: its bound and its linear bound (CROWN's, valid on the whole
sub-box) bound them too, and a child those already prune is never bounded itself; and the α-CROWN slope
search of each child starts from its parent's best slopes. (How much each choice here saves: bench/README.md,
"Figures behind the engine's defaults".)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from verigan._typing import Array, BoolArray, IntArray
from verigan.bounds.base import Layers, check_boxes, widen
from verigan.bounds.linear import objective_upper
from verigan.networks.network import Network
from verigan.optimize.search import BRANCHING as BRANCHING
from verigan.optimize.search import SPLITS_PER_ROUND as SPLITS_PER_ROUND
from verigan.optimize.search import Search, search_of


def branching_score(rule: str, attribution: Array, smear: Array | None) -> Array:
    """Per-input score ``(B, n)`` of a sub-box; the input with the highest is bisected (``"widest"`` is scored
    by `maximize` itself).

    ``"mixed"`` adds the two sensitivities as shares of their box's total, so each counts as much: on the
    published network it spends fewer splits than attribution alone and leaves fewer bounds far from their
    best value (figures: bench/README.md).
    """
    if rule in ("sensitivity", "mixed"):
        if smear is None:
            raise ValueError(f"branching {rule!r} needs the smear scores")
        if rule == "sensitivity":
            return smear
        share = [x / np.maximum(x.sum(axis=1, keepdims=True), 1e-300) for x in (attribution, smear)]
        return share[0] + share[1]
    return attribution


ASCENT_STEPS = 40
"""Steps of `maximize`'s projected gradient ascent for problems that stop short of tol."""


def _value_and_gradient(layers: Layers, x: Array, c: Array) -> tuple[Array, Array]:
    """``c . f(x)`` and ``d(c . f)/dx`` at points ``x`` ``(P, n)`` (one objective ``c`` ``(P, m)`` each), in
    float64, every row on its own (einsum's loops, not BLAS: the same digits whatever the other rows)."""
    masks, h = [], x
    for k in range(len(layers.weights) - 1):
        h = np.einsum("pi,ji->pj", h, layers.weights[k]) + layers.biases[k]
        masks.append(h > 0)
        h = np.maximum(h, 0)
    value = ((np.einsum("pi,ji->pj", h, layers.weights[-1]) + layers.biases[-1]) * c).sum(axis=1)
    g = np.einsum("pm,mi->pi", c, layers.weights[-1])
    for k in range(len(masks) - 1, -1, -1):
        g = np.einsum("pj,ji->pi", g * masks[k], layers.weights[k])
    return value, g


def _best_per_owner(owner: IntArray, values: Array) -> IntArray:
    """The index of each owner's highest value."""
    order = np.lexsort((-values, owner))
    first = np.ones(order.size, dtype=bool)
    first[1:] = owner[order][1:] != owner[order][:-1]
    return order[first]


@dataclass(frozen=True)
class OptimizeResult:
    """Certified maxima of ``c . f`` for problems ``index``.

    ``value <= max <= bound``: ``value`` is attained at ``point`` (a concrete evaluation), ``bound`` is sound.
    ``n_splits`` bisections were spent; ``converged`` is ``bound - value <= tol``.
    """

    index: IntArray
    value: Array
    bound: Array
    point: Array
    n_splits: IntArray
    converged: BoolArray

    @property
    def gap(self) -> Array:
        return self.bound - self.value


@dataclass(frozen=True)
class _Pool:
    """Open sub-boxes of all problems: bounds ``lo, hi`` ``(N, n)``, upper bound ``ub``, branching score, owner,
    the `_Inheritance` slot of what they hand their children, and their linear bound ``linear`` ``(N, n + 1)``
    (CROWN's map on ``x`` and offset, `ObjectiveBound`), which also bounds their children."""

    lo: Array
    hi: Array
    ub: Array
    score: Array
    owner: IntArray
    slot: IntArray
    linear: Array

    @classmethod
    def empty(cls, n: int) -> _Pool:
        none = np.empty(0, dtype=np.int64)
        return cls(np.empty((0, n)), np.empty((0, n)), np.empty(0), np.empty((0, n)), none, none, np.empty((0, n + 1)))

    def keep(self, mask) -> _Pool:
        return _Pool(*(getattr(self, f.name)[mask] for f in fields(self)))

    def extend(self, *parts) -> _Pool:
        return _Pool(*(np.concatenate([getattr(self, f.name), p]) for f, p in zip(fields(self), parts, strict=True)))


class _Inheritance:
    """What the open sub-boxes hand their children, one row per slot: their best lower slopes (α-CROWN's warm
    start; uint8 in 1/255, slopes need no precision: any value in [0, 1] is sound) and their live neurons (packed
    bits; a neuron dead on a box is dead on its children, which drop it: `objective_upper`'s ``candidates``).

    The pool holds slot numbers, so pruning and selecting sub-boxes never copies these rows; freed slots are
    reused.
    """

    def __init__(self, width: int):
        self.width = width
        self.rows = np.zeros((0, width), dtype=np.uint8)
        self.live = np.zeros((0, (width + 7) // 8), dtype=np.uint8)
        self.free = np.empty(0, dtype=np.int64)

    def put(self, slopes: Array, live: BoolArray) -> IntArray:
        k = slopes.shape[0]
        if self.free.size < k:
            old = self.rows.shape[0]
            grow = max(k - self.free.size, old)
            self.rows = np.concatenate([self.rows, np.zeros((grow, self.rows.shape[1]), dtype=np.uint8)])
            self.live = np.concatenate([self.live, np.zeros((grow, self.live.shape[1]), dtype=np.uint8)])
            self.free = np.concatenate([np.arange(old, old + grow), self.free])
        slots, self.free = self.free[self.free.size - k :], self.free[: self.free.size - k]
        self.rows[slots] = slopes
        self.live[slots] = np.packbits(live, axis=1)
        return slots

    def take(self, slots: IntArray) -> tuple[npt.NDArray[np.uint8], BoolArray]:
        """The slopes and live neurons of ``slots``, which are freed."""
        slopes = self.rows[slots]
        live = np.unpackbits(self.live[slots], axis=1, count=self.width).astype(bool)
        self.release(slots)
        return slopes, live

    def release(self, slots: IntArray) -> None:
        self.free = np.concatenate([self.free, slots])


def maximize(
    network: Network,
    lower,
    upper,
    c,
    search: Search | None = None,
    *,
    on_finish: Callable[[OptimizeResult], None] | None = None,
    **overrides: Any,
) -> OptimizeResult:
    """Certified maximum of ``c_i . f(x)`` over box ``i``, for every problem ``i`` at once.

    Arguments:
        network: the network ``f`` (its domain clip is removed by intersecting the boxes with it).
        lower, upper: one box per problem, ``(P, n)``.
        c: objective coefficients, ``(P, m)`` or ``(m,)``; use ``-c`` to minimise.
        search: the `Search` settings (default `Search()`); ``overrides`` change single fields of it:
        tol: absolute gap at which a problem is converged.
        max_splits: bisections per problem (the paper's budget: 1000).
        branching: ``"attribution"`` (the input owed the most relaxation error in the box's bound, see
            `verigan.bounds.linear.backward`), ``"sensitivity"`` (largest smear: gradient bound x width, as
            ReluVal), ``"mixed"`` (both, as shares of their box's total; `branching_score`) or ``"widest"``
            (largest width relative to the problem's box). Mixed measured best on the published network.
        alpha_steps: steps of optimisation of the backward pass's lower slopes per sub-box (α-CROWN; 0 is
            CROWN's adaptive slopes): more bounds converge at the same budget, at about the same time per cell.
        batch_size: sub-boxes per bound call. The compiled kernel bounds each sub-box on its own, so only the
            calls' overhead depends on it, not the results (nor, measured, the time).
        max_active: problems in flight at once.
        splits_per_round: sub-boxes each problem bisects per round; ``None`` fills the batch
            (``batch_size // (2 * active problems)``, at least 1). A fixed number makes every problem's
            search independent of which other problems run beside it; 1 is pure best-first, which measured
            faster than filling the batch on the published network (same converged share), and
            `SPLITS_PER_ROUND` (the default) faster again (figures: bench/README.md).
        on_finish: called with the `OptimizeResult` of each group of problems as they finish.

    Returns:
        `OptimizeResult` for all problems, in order.
    """
    search = search_of(search, overrides)
    tol, max_splits, branching, alpha_steps = search.tol, search.max_splits, search.branching, search.alpha_steps
    batch_size, max_active, splits_per_round = search.batch_size, search.max_active, search.splits_per_round
    lower, upper = check_boxes(network, lower, upper)
    layers = Layers.of(network)
    smear = branching in ("sensitivity", "mixed")
    n_problems, n = lower.shape
    c = np.broadcast_to(np.asarray(c, dtype=np.float64), (n_problems, layers.n_outputs)).copy()
    root_width = np.where(upper > lower, upper - lower, 1.0)

    best = np.full(n_problems, -np.inf)
    best_x = (lower + upper) / 2
    pruned = np.full(n_problems, -np.inf)
    splits = np.zeros(n_problems, dtype=np.int64)
    done = np.zeros(n_problems, dtype=bool)
    pool = _Pool.empty(n)
    inherited_rows = _Inheritance(layers.hidden_width)
    next_problem = 0
    active = np.empty(0, dtype=np.int64)

    def bound_boxes(lo, hi, owner, start=None, candidates=None):
        """Bounds, scores, slopes and live neurons of sub-boxes (slope search from ``start``, neurons outside
        ``candidates`` dead: their parents'), and concrete values at centres and linear-bound corners.

        Boxes are bounded in chunks of ``batch_size``, in problem order.
        """
        ub = np.empty(lo.shape[0])
        score = np.empty_like(lo)
        linear = np.empty((lo.shape[0], n + 1))
        found = np.empty((lo.shape[0], inherited_rows.width), dtype=np.uint8)
        live = np.empty((lo.shape[0], inherited_rows.width), dtype=bool)
        order = np.argsort(owner, kind="stable")
        points = np.empty((2, lo.shape[0], n))
        screened = np.empty((2, lo.shape[0]))
        for e in (order[start : start + batch_size] for start in range(0, order.size, batch_size)):
            above = best[owner[e]] + tol
            ob = objective_upper(
                layers,
                lo[e],
                hi[e],
                c[owner[e]],
                alpha_steps,
                above,
                smear,
                None if start is None else start[e],
                None if candidates is None else candidates[e],
            )
            sensitivity = branching_score(branching, ob.attribution, ob.gradient * (hi[e] - lo[e]) if smear else None)
            ub[e], score[e], found[e], live[e] = ob.bound, sensitivity, ob.slopes, ob.live
            linear[e] = np.concatenate([ob.direction, ob.offset[:, None]], axis=1)
            # concrete candidates: the centre and the corner that maximises the linear bound
            points[0, e], points[1, e] = (lo[e] + hi[e]) / 2, np.where(ob.direction >= 0, hi[e], lo[e])
            screened[:, e] = ob.values.T
        points = points.reshape(-1, n)
        both = np.concatenate([owner, owner])
        # each problem's best candidate: its value is attained (computed in float64 on the box's live neurons,
        # box by box, so it does not depend on which other boxes share the call)
        top = _best_per_owner(both, screened.ravel())
        who, points, values = both[top], points[top], screened.ravel()[top]
        better = values > best[who]
        best[who[better]] = values[better]
        best_x[who[better]] = points[better]
        return ub, score, inherited_rows.put(found, live), linear

    def ascend(problems):
        """Projected sign-gradient ascent from the best points of ``problems`` (those stopping short of tol),
        steps shrinking from a tenth of the box to 1e-5 of it: raises the attained value, so the gap reported
        is nearer the bound's true distance to the maximum."""
        if not problems.size:
            return
        lo, hi, cp = lower[problems], upper[problems], c[problems]
        x, value = best_x[problems], best[problems]
        grad = _value_and_gradient(layers, x, cp)[1]
        for step in np.geomspace(0.1, 1e-5, ASCENT_STEPS):
            trial = np.clip(x + step * (hi - lo) * np.sign(grad), lo, hi)
            trial_value, trial_grad = _value_and_gradient(layers, trial, cp)
            better = trial_value > value
            x, value = np.where(better[:, None], trial, x), np.where(better, trial_value, value)
            grad = np.where(better[:, None], trial_grad, grad)
        best[problems], best_x[problems] = value, x

    results = []
    while True:
        # admit new problems into the active window
        room = max_active - active.size
        if room > 0 and next_problem < n_problems:
            new = np.arange(next_problem, min(n_problems, next_problem + room))
            next_problem = new[-1] + 1
            ub, score, slot, linear = bound_boxes(lower[new], upper[new], new)
            pool = pool.extend(lower[new], upper[new], ub, score, new, slot, linear)
            active = np.concatenate([active, new])
        if active.size == 0:
            break

        # prune sub-boxes that cannot beat the best value by more than tol, remembering their bounds
        drop = pool.ub <= best[pool.owner] + tol
        if drop.any():
            np.maximum.at(pruned, pool.owner[drop], pool.ub[drop])
            inherited_rows.release(pool.slot[drop])
            pool = pool.keep(~drop)

        # current certified bound and stopping rule, per active problem
        open_max = np.full(n_problems, -np.inf)
        np.maximum.at(open_max, pool.owner, pool.ub)
        bound = np.maximum(np.maximum(open_max, pruned), best)
        count = np.bincount(pool.owner, minlength=n_problems)
        stop = (bound[active] - best[active] <= tol) | (splits[active] >= max_splits) | (count[active] == 0)
        if stop.any():
            finished = active[stop]
            ascend(finished[bound[finished] - best[finished] > tol])
            done[finished] = True
            result = OptimizeResult(
                finished,
                best[finished].copy(),
                bound[finished].copy(),
                best_x[finished].copy(),
                splits[finished].copy(),
                bound[finished] - best[finished] <= tol,
            )
            results.append(result)
            if on_finish is not None:
                on_finish(result)
            active = active[~stop]
            inherited_rows.release(pool.slot[done[pool.owner]])
            pool = pool.keep(~done[pool.owner])
            continue

        # select each active problem's k highest-bound sub-boxes
        k = max(1, batch_size // (2 * active.size)) if splits_per_round is None else splits_per_round
        order = np.lexsort((-pool.ub, pool.owner))
        owner_sorted = pool.owner[order]
        starts = np.searchsorted(owner_sorted, owner_sorted, side="left")
        rank = np.arange(order.size) - starts
        allowance = np.minimum(k, max_splits - splits)
        chosen = order[rank < allowance[owner_sorted]]
        lo, hi, score, owner = pool.lo[chosen], pool.hi[chosen], pool.score[chosen], pool.owner[chosen]
        (parent, parent_live), parent_ub = inherited_rows.take(pool.slot[chosen]), pool.ub[chosen]
        parent_linear = pool.linear[chosen]
        keep = np.ones(pool.ub.size, dtype=bool)
        keep[chosen] = False
        pool = pool.keep(keep)
        np.add.at(splits, owner, 1)

        # bisect along the chosen dimension and bound the children
        width = hi - lo
        score = width / root_width[owner] if branching == "widest" else score
        score = np.where(width > 0, score, -1.0)
        dim = np.argmax(score, axis=1)
        rows = np.arange(dim.size)
        cut = (lo[rows, dim] + hi[rows, dim]) / 2
        left_hi = hi.copy()
        left_hi[rows, dim] = cut
        right_lo = lo.copy()
        right_lo[rows, dim] = cut
        child_lo = np.concatenate([lo, right_lo])
        child_hi = np.concatenate([left_hi, hi])
        child_owner = np.concatenate([owner, owner])
        # the parent's bounds hold on its children: those they already prune need no bound of their own
        a = np.concatenate([parent_linear, parent_linear])
        inherited = a[:, n] + (a[:, :n] * (child_lo + child_hi) / 2).sum(axis=1)
        inherited = widen(inherited, inherited + (np.abs(a[:, :n]) * (child_hi - child_lo) / 2).sum(axis=1))[1]
        inherited = np.minimum(inherited, np.concatenate([parent_ub, parent_ub]))
        skip = inherited <= best[child_owner] + tol
        np.maximum.at(pruned, child_owner[skip], inherited[skip])
        go = np.flatnonzero(~skip)
        child_lo, child_hi, child_owner, inherited = child_lo[go], child_hi[go], child_owner[go], inherited[go]
        start, candidates = np.concatenate([parent, parent])[go], np.concatenate([parent_live, parent_live])[go]
        ub, child_score, slot, linear = bound_boxes(child_lo, child_hi, child_owner, start, candidates)
        ub = np.minimum(ub, inherited)
        pool = pool.extend(child_lo, child_hi, ub, child_score, child_owner, slot, linear)

    index = np.concatenate([r.index for r in results]) if results else np.empty(0, dtype=np.int64)
    order = np.argsort(index)
    return OptimizeResult(
        index[order],
        np.concatenate([r.value for r in results])[order],
        np.concatenate([r.bound for r in results])[order],
        np.concatenate([r.point for r in results])[order],
        np.concatenate([r.n_splits for r in results])[order],
        np.concatenate([r.converged for r in results])[order],
    )
