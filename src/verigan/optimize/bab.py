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

The loop is `BranchAndBound`; only its bound step is the objective's: `maximize` bounds ``c . f`` (`_Maximize`),
`verigan.recall.certified_distance` minus the distance from an image to a generator's images.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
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


Carry = tuple[npt.NDArray[Any], ...]
"""What a bound step keeps per sub-box for its children (`Pool.carry`)."""


@dataclass(frozen=True)
class Pool:
    """Open sub-boxes of all problems: bounds ``lo, hi`` ``(N, n)``, upper bound ``ub`` of the objective, the
    branching score (the input with the highest is bisected), owner, and what the bound step hands the box's
    children (``carry``: `maximize`'s `_Inheritance` slot and CROWN's linear bound ``(N, n + 1)``, which also
    bounds the children)."""

    lo: Array
    hi: Array
    ub: Array
    score: Array
    owner: IntArray
    carry: Carry = ()

    @classmethod
    def empty(cls, n: int, carry: Carry = ()) -> Pool:
        return cls(np.empty((0, n)), np.empty((0, n)), np.empty(0), np.empty((0, n)), np.empty(0, np.int64), carry)

    def keep(self, rows) -> Pool:
        """The sub-boxes ``rows`` (a mask or indices), in that order."""
        lo, hi, ub, score, owner = (a[rows] for a in self.boxes)
        return Pool(lo, hi, ub, score, owner, tuple(a[rows] for a in self.carry))

    def extend(self, other: Pool) -> Pool:
        """These sub-boxes, then ``other``'s."""
        lo, hi, ub, score, owner = (np.concatenate([a, b]) for a, b in zip(self.boxes, other.boxes, strict=True))
        return Pool(
            lo, hi, ub, score, owner, tuple(np.concatenate(p) for p in zip(self.carry, other.carry, strict=True))
        )

    @property
    def boxes(self) -> tuple[Array, Array, Array, Array, IntArray]:
        return self.lo, self.hi, self.ub, self.score, self.owner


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
    return _Maximize(Layers.of(network), lower, upper, c, search).run(on_finish)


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
    branch and bound splits next (`BranchAndBound.select`)."""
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


class BranchAndBound:
    """One branch and bound over many problems, maximising each problem's objective over its box: per problem
    the best attained value and point, the largest pruned bound, the splits spent; the pool of open sub-boxes;
    the window of active problems. Each round is `admit`, `prune`, then `finish` (problems that stop) or
    `branch` (`select`, `bisect`, bound).

    A subclass is the objective: it bounds sub-boxes (`roots`: the first ones of new problems; `children`: the
    halves of split ones), giving each a sound upper bound and a branching score, and raises the best values
    with the points it evaluates (`attain`). `maximize` is ``c . f(x)``; `verigan.recall.certified_distance`
    is minus a distance. ``cap`` (None: none) is the most sub-boxes split per round in all.
    """

    cap: int | None = None

    def __init__(self, search: Search, n: int, points: Array, carry: Carry = ()):
        """Sub-boxes of ``n`` inputs; ``points`` ``(P, k)``: each problem's point until one is attained;
        ``carry``: empty arrays of what the bound step keeps per sub-box (`Pool.carry`)."""
        self.search = search
        n_problems = points.shape[0]
        self.best = np.full(n_problems, -np.inf)
        self.best_x = points.copy()
        self.pruned = np.full(n_problems, -np.inf)
        self.splits = np.zeros(n_problems, dtype=np.int64)
        self.done = np.zeros(n_problems, dtype=bool)
        self.next_problem = 0
        self.active = np.empty(0, dtype=np.int64)
        self.pool = Pool.empty(n, carry)

    @property
    def n_problems(self) -> int:
        return self.best.size

    def roots(self, problems: IntArray) -> Pool:
        """The bounded first sub-boxes of ``problems``."""
        raise NotImplementedError

    def children(self, parents: Pool, lo: Array, hi: Array) -> Pool:
        """The bounded halves ``lo, hi`` ``(2B, n)`` of ``parents`` (lower halves first); may leave out halves
        whose bound is known already, remembering it (``pruned``)."""
        raise NotImplementedError

    def drop(self, rows: Pool) -> None:
        """Sub-boxes leave the pool (pruned, or their problem finished)."""

    def polish(self, problems: IntArray) -> None:
        """Raise the best values of ``problems``, which stop short of tol (nothing by default)."""

    def run(self, on_finish: Callable[[OptimizeResult], None] | None = None) -> OptimizeResult:
        """Rounds until every problem stops; the results by problem (``on_finish``: each group as it stops)."""
        results = []
        while self.admit():
            self.prune()
            finished = self.finish()
            if finished is not None:
                results.append(finished)
                if on_finish is not None:
                    on_finish(finished)
                continue
            self.branch()
        return _in_order(results)

    def admit(self) -> bool:
        """Bring new problems into the active window (their root boxes bounded); False when none is left."""
        room = self.search.max_active - self.active.size
        if room > 0 and self.next_problem < self.n_problems:
            new = np.arange(self.next_problem, min(self.n_problems, self.next_problem + room))
            self.next_problem = new[-1] + 1
            self.pool = self.pool.extend(self.roots(new))
            self.active = np.concatenate([self.active, new])
        return self.active.size > 0

    def prune(self) -> None:
        """Drop the sub-boxes that cannot beat their problem's best value by more than tol, remembering their
        bounds."""
        pool = self.pool
        drop = pool.ub <= self.best[pool.owner] + self.search.tol
        if drop.any():
            np.maximum.at(self.pruned, pool.owner[drop], pool.ub[drop])
            self.drop(pool.keep(drop))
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
        self.polish(finished[bound[finished] - best[finished] > tol])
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
        self.drop(pool.keep(self.done[pool.owner]))
        self.pool = pool.keep(~self.done[pool.owner])
        return result

    def branch(self) -> None:
        """Select each active problem's most promising sub-boxes, bisect them, bound the children."""
        chosen = self.select()
        parents = self.pool.keep(chosen)
        rest = np.ones(self.pool.ub.size, dtype=bool)
        rest[chosen] = False
        self.pool = self.pool.keep(rest)
        np.add.at(self.splits, parents.owner, 1)
        lo, hi = bisect(parents.lo, parents.hi, np.argmax(parents.score, axis=1))
        self.pool = self.pool.extend(self.children(parents, lo, hi))

    def select(self) -> IntArray:
        """Pool rows of each active problem's k highest-bound sub-boxes (k: `Search.splits_per_round`, within
        the problem's remaining splits), at most ``cap`` in all (the first problems' first)."""
        pool, s = self.pool, self.search
        k = max(1, s.batch_size // (2 * self.active.size)) if s.splits_per_round is None else s.splits_per_round
        chosen = select_per_owner(-pool.ub, pool.owner, np.minimum(k, s.max_splits - self.splits))
        return chosen if self.cap is None else chosen[: self.cap]

    def attain(self, owner: IntArray, values: Array, points: Array) -> None:
        """Concrete values of the objective at ``points``, of problems ``owner``: each problem's highest raises
        its best value (ties: the first)."""
        top = _best_per_owner(owner, values)
        who, points, values = owner[top], points[top], values[top]
        better = values > self.best[who]
        self.best[who[better]] = values[better]
        self.best_x[who[better]] = points[better]


class _Maximize(BranchAndBound):
    """`maximize`'s objective ``c . f(x)``: CROWN / α-CROWN bounds of the network, the parents' bounds and
    slopes handed to their children (`_Inheritance`), gradient ascent for problems that stop short."""

    def __init__(self, layers: Layers, lower: Array, upper: Array, c, search: Search):
        n_problems, self.n = lower.shape
        carry = (np.empty(0, dtype=np.int64), np.empty((0, self.n + 1)))
        super().__init__(search, self.n, (lower + upper) / 2, carry)
        self.layers, self.lower, self.upper = layers, lower, upper
        self.smear = search.branching in ("sensitivity", "mixed")
        self.c = np.broadcast_to(np.asarray(c, dtype=np.float64), (n_problems, layers.n_outputs)).copy()
        self.root_width = np.where(upper > lower, upper - lower, 1.0)
        self.inherited = _Inheritance(layers.hidden_width)

    def roots(self, problems: IntArray) -> Pool:
        return self.bound(self.lower[problems], self.upper[problems], problems)

    def drop(self, rows: Pool) -> None:
        self.inherited.release(rows.carry[0])

    def children(self, parents: Pool, lo: Array, hi: Array) -> Pool:
        """The parent's bounds hold on its children: those they already prune need no bound of their own."""
        parent, parent_live = self.inherited.take(parents.carry[0])
        owner, n = np.concatenate([parents.owner, parents.owner]), self.n
        a = np.concatenate([parents.carry[1], parents.carry[1]])
        inherited = a[:, n] + (a[:, :n] * (lo + hi) / 2).sum(axis=1)
        inherited = widen(inherited, inherited + (np.abs(a[:, :n]) * (hi - lo) / 2).sum(axis=1))[1]
        inherited = np.minimum(inherited, np.concatenate([parents.ub, parents.ub]))
        skip = inherited <= self.best[owner] + self.search.tol
        np.maximum.at(self.pruned, owner[skip], inherited[skip])
        go = np.flatnonzero(~skip)
        start, candidates = np.concatenate([parent, parent])[go], np.concatenate([parent_live, parent_live])[go]
        pool = self.bound(lo[go], hi[go], owner[go], start, candidates)
        return replace(pool, ub=np.minimum(pool.ub, inherited[go]))

    def bound(self, lo, hi, owner, start=None, candidates=None) -> Pool:
        """Bounds, scores, slopes and live neurons of sub-boxes (slope search from ``start``, neurons outside
        ``candidates`` dead: their parents'), and concrete values at centres and linear-bound corners, which
        raise the best values.

        Boxes are bounded in chunks of ``batch_size``, in problem order.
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
        # each problem's best candidate: its value is attained (computed in float64 on the box's live neurons,
        # box by box, so it does not depend on which other boxes share the call)
        self.attain(np.concatenate([owner, owner]), screened.ravel(), points.reshape(-1, n))
        # the input bisected: the highest-scoring (the widest relative to the problem's box for "widest")
        width = hi - lo
        score = width / self.root_width[owner] if s.branching == "widest" else score
        score = np.where(width > 0, score, -1.0)
        return Pool(lo, hi, ub, score, owner, (self.inherited.put(found, live), linear))

    def polish(self, problems: IntArray) -> None:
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
