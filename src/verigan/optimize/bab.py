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

from verigan._parallel import one_blas_thread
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


@one_blas_thread()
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
    lower, upper = check_boxes(network, lower, upper)
    state = _BranchAndBound(Layers.of(network), lower, upper, c, search)
    results = []
    while state.admit():
        state.prune()
        finished = state.finish()
        if finished is not None:
            results.append(finished)
            if on_finish is not None:
                on_finish(finished)
            continue
        state.branch()
    return _in_order(results)


def _in_order(results: list[OptimizeResult]) -> OptimizeResult:
    """The results of every group of finished problems, by problem index."""
    index = np.concatenate([r.index for r in results]) if results else np.empty(0, dtype=np.int64)
    order = np.argsort(index)
    return OptimizeResult(
        index[order],
        *(np.concatenate([getattr(r, f.name) for r in results])[order] for f in fields(OptimizeResult)[1:]),
    )


def select_per_owner(key: Array, owner: IntArray, allowance: IntArray) -> IntArray:
    """Rows of each owner's ``allowance[owner]`` lowest ``key`` values (ties in row order): the sub-boxes a
    branch and bound splits next (`maximize`, and `verigan.recall.certified_distance`)."""
    order = np.lexsort((key, owner))
    owner_sorted = owner[order]
    starts = np.searchsorted(owner_sorted, owner_sorted, side="left")
    rank = np.arange(order.size) - starts
    return order[rank < allowance[owner_sorted]]


def bisect(lo: Array, hi: Array, dim: IntArray) -> tuple[Array, Array]:
    """The two halves of boxes ``(B, n)`` cut at the middle of input ``dim`` (B,): ``(lower, upper)`` corners
    ``(2B, n)``, the lower halves first."""
    rows = np.arange(dim.size)
    cut = (lo[rows, dim] + hi[rows, dim]) / 2
    left_hi = hi.copy()
    left_hi[rows, dim] = cut
    right_lo = lo.copy()
    right_lo[rows, dim] = cut
    return np.concatenate([lo, right_lo]), np.concatenate([left_hi, hi])


class _BranchAndBound:
    """The state of one `maximize` call: per problem the best attained value and point, the largest pruned
    bound, the splits spent; the pool of open sub-boxes; and the window of active problems. Each round is
    `admit`, `prune`, then `finish` (problems that stop) or `branch` (select, bisect, bound)."""

    def __init__(self, layers: Layers, lower: Array, upper: Array, c, search: Search):
        self.layers, self.lower, self.upper, self.search = layers, lower, upper, search
        self.smear = search.branching in ("sensitivity", "mixed")
        n_problems, self.n = lower.shape
        self.c = np.broadcast_to(np.asarray(c, dtype=np.float64), (n_problems, layers.n_outputs)).copy()
        self.root_width = np.where(upper > lower, upper - lower, 1.0)
        self.best = np.full(n_problems, -np.inf)
        self.best_x = (lower + upper) / 2
        self.pruned = np.full(n_problems, -np.inf)
        self.splits = np.zeros(n_problems, dtype=np.int64)
        self.done = np.zeros(n_problems, dtype=bool)
        self.pool = _Pool.empty(self.n)
        self.inherited = _Inheritance(layers.hidden_width)
        self.next_problem = 0
        self.active = np.empty(0, dtype=np.int64)

    @property
    def n_problems(self) -> int:
        return self.best.size

    def admit(self) -> bool:
        """Bring new problems into the active window (their root boxes bounded); False when none is left."""
        room = self.search.max_active - self.active.size
        if room > 0 and self.next_problem < self.n_problems:
            new = np.arange(self.next_problem, min(self.n_problems, self.next_problem + room))
            self.next_problem = new[-1] + 1
            ub, score, slot, linear = self.bound(self.lower[new], self.upper[new], new)
            self.pool = self.pool.extend(self.lower[new], self.upper[new], ub, score, new, slot, linear)
            self.active = np.concatenate([self.active, new])
        return self.active.size > 0

    def prune(self) -> None:
        """Drop the sub-boxes that cannot beat their problem's best value by more than tol, remembering their
        bounds."""
        pool = self.pool
        drop = pool.ub <= self.best[pool.owner] + self.search.tol
        if drop.any():
            np.maximum.at(self.pruned, pool.owner[drop], pool.ub[drop])
            self.inherited.release(pool.slot[drop])
            self.pool = pool.keep(~drop)

    def finish(self) -> OptimizeResult | None:
        """The active problems that stop (converged, out of splits or of sub-boxes), removed with their
        sub-boxes; None when all go on."""
        tol, pool, best, active = self.search.tol, self.pool, self.best, self.active
        open_max = np.full(self.n_problems, -np.inf)
        np.maximum.at(open_max, pool.owner, pool.ub)
        bound = np.maximum(np.maximum(open_max, self.pruned), best)
        count = np.bincount(pool.owner, minlength=self.n_problems)
        stop = (bound[active] - best[active] <= tol) | (self.splits[active] >= self.search.max_splits)
        stop |= count[active] == 0
        if not stop.any():
            return None
        finished = active[stop]
        self.ascend(finished[bound[finished] - best[finished] > tol])
        self.done[finished] = True
        result = OptimizeResult(
            finished,
            best[finished].copy(),
            bound[finished].copy(),
            self.best_x[finished].copy(),
            self.splits[finished].copy(),
            bound[finished] - best[finished] <= tol,
        )
        self.active = active[~stop]
        self.inherited.release(pool.slot[self.done[pool.owner]])
        self.pool = pool.keep(~self.done[pool.owner])
        return result

    def branch(self) -> None:
        """Select each active problem's most promising sub-boxes, bisect them, bound the children."""
        chosen = self.select()
        pool = self.pool
        lo, hi, score, owner = pool.lo[chosen], pool.hi[chosen], pool.score[chosen], pool.owner[chosen]
        (parent, parent_live), parent_ub = self.inherited.take(pool.slot[chosen]), pool.ub[chosen]
        parent_linear = pool.linear[chosen]
        keep = np.ones(pool.ub.size, dtype=bool)
        keep[chosen] = False
        self.pool = pool.keep(keep)
        np.add.at(self.splits, owner, 1)
        child_lo, child_hi = self.bisect(lo, hi, score, owner)
        child_owner = np.concatenate([owner, owner])
        # the parent's bounds hold on its children: those they already prune need no bound of their own
        n = self.n
        a = np.concatenate([parent_linear, parent_linear])
        inherited = a[:, n] + (a[:, :n] * (child_lo + child_hi) / 2).sum(axis=1)
        inherited = widen(inherited, inherited + (np.abs(a[:, :n]) * (child_hi - child_lo) / 2).sum(axis=1))[1]
        inherited = np.minimum(inherited, np.concatenate([parent_ub, parent_ub]))
        skip = inherited <= self.best[child_owner] + self.search.tol
        np.maximum.at(self.pruned, child_owner[skip], inherited[skip])
        go = np.flatnonzero(~skip)
        child_lo, child_hi, child_owner, inherited = child_lo[go], child_hi[go], child_owner[go], inherited[go]
        start, candidates = np.concatenate([parent, parent])[go], np.concatenate([parent_live, parent_live])[go]
        ub, child_score, slot, linear = self.bound(child_lo, child_hi, child_owner, start, candidates)
        ub = np.minimum(ub, inherited)
        self.pool = self.pool.extend(child_lo, child_hi, ub, child_score, child_owner, slot, linear)

    def select(self) -> IntArray:
        """Pool rows of each active problem's k highest-bound sub-boxes (k: `Search.splits_per_round`, within
        the problem's remaining splits)."""
        pool, s = self.pool, self.search
        k = max(1, s.batch_size // (2 * self.active.size)) if s.splits_per_round is None else s.splits_per_round
        return select_per_owner(-pool.ub, pool.owner, np.minimum(k, s.max_splits - self.splits))

    def bisect(self, lo: Array, hi: Array, score: Array, owner: IntArray) -> tuple[Array, Array]:
        """The two halves of each box along its highest-scoring input (the widest, relative to the problem's
        box, for ``"widest"``): lower halves first, then upper halves."""
        width = hi - lo
        score = width / self.root_width[owner] if self.search.branching == "widest" else score
        score = np.where(width > 0, score, -1.0)
        return bisect(lo, hi, np.argmax(score, axis=1))

    def bound(self, lo, hi, owner, start=None, candidates=None):
        """Bounds, scores, slopes and live neurons of sub-boxes (slope search from ``start``, neurons outside
        ``candidates`` dead: their parents'), and concrete values at centres and linear-bound corners, which
        raise the best values.

        Boxes are bounded in chunks of ``batch_size``, in problem order. Returns ``(ub, score, slot, linear)``.
        """
        n, s, best = self.n, self.search, self.best
        ub = np.empty(lo.shape[0])
        score = np.empty_like(lo)
        linear = np.empty((lo.shape[0], n + 1))
        found = np.empty((lo.shape[0], self.inherited.width), dtype=np.uint8)
        live = np.empty((lo.shape[0], self.inherited.width), dtype=bool)
        order = np.argsort(owner, kind="stable")
        points = np.empty((2, lo.shape[0], n))
        screened = np.empty((2, lo.shape[0]))
        for e in (order[a : a + s.batch_size] for a in range(0, order.size, s.batch_size)):
            above = best[owner[e]] + s.tol
            ob = objective_upper(
                self.layers,
                lo[e],
                hi[e],
                self.c[owner[e]],
                s.alpha_steps,
                above,
                self.smear,
                None if start is None else start[e],
                None if candidates is None else candidates[e],
            )
            smear = ob.gradient * (hi[e] - lo[e]) if self.smear else None
            ub[e], score[e], found[e], live[e] = (
                ob.bound,
                branching_score(s.branching, ob.attribution, smear),
                ob.slopes,
                ob.live,
            )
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
        self.best_x[who[better]] = points[better]
        return ub, score, self.inherited.put(found, live), linear

    def ascend(self, problems: IntArray) -> None:
        """Projected sign-gradient ascent from the best points of ``problems`` (those stopping short of tol),
        steps shrinking from a tenth of the box to 1e-5 of it: raises the attained value, so the gap reported
        is nearer the bound's true distance to the maximum."""
        if not problems.size:
            return
        lo, hi, cp = self.lower[problems], self.upper[problems], self.c[problems]
        x, value = self.best_x[problems], self.best[problems]
        grad = _value_and_gradient(self.layers, x, cp)[1]
        for step in np.geomspace(0.1, 1e-5, ASCENT_STEPS):
            trial = np.clip(x + step * (hi - lo) * np.sign(grad), lo, hi)
            trial_value, trial_grad = _value_and_gradient(self.layers, trial, cp)
            better = trial_value > value
            x, value = np.where(better[:, None], trial, x), np.where(better, trial_value, value)
            grad = np.where(better[:, None], trial_grad, grad)
        self.best[problems], self.best_x[problems] = value, x
