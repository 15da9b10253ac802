"""Beyond the paper: sub-cell successors and unrolled multi-step edges, refined where they change the answer.

The paper's successor of a cell uses one steering interval [φ_min, φ_max] for the whole cell and snaps the
successor box to the grid after every control step. Here the edges of the graph over the base grid's cells are
``m`` control steps long (``steps``; 1 gives sub-cell successors alone):

* a cell is split into 2^L × 2^L sub-cells (level L), each with its own certified steering bounds (from
  ``bounds_fn``, intersected with its parent's: both are sound over the sub-cell);
* each sub-cell's successor box (the corner rule, `verigan.reach.dynamics`) is *carried as a box*: its steering
  bounds are computed over that box with a fresh latent box, and so on for ``m`` steps; only the box after
  ``m`` steps is snapped to the cells it touches (the closed, clamped overlap rule of
  `verigan.reach.successors`). A cell's successors are the union over its sub-cells.
* A state leaving the runway at an intermediate step (an intermediate box with p < −10 or p > 10) is a
  failure of the cell (P1): skipping those steps would be unsound.

Why it is sound. Every state of a sub-cell under every latent code and steering in its bounds lies, after one
step, in the corner-rule box (under the rule's monotonicity conditions, checked per box: a box breaking them is
"unknown", i.e. may go anywhere and fails); every state in that box is steered within the bounds computed over
it; by induction the state after ``m`` steps lies in the last box, so it lies in some cell that box touches. A
sub-box's children are inside it in floating point too (the sub-cell edges are exact binary fractions of the
cell and the corner rule is monotone in its box and its steering interval), so bounds computed for a parent's
``k``-th box are sound for its children's ``k``-th boxes and are intersected with theirs. Intermediate boxes
are widened outward by `INTERMEDIATE_MARGIN` before their steering bounds are computed, which covers the real
(not only the floating-point) trajectories. The base edges (before any refinement) are the paper's one-step
graph composed ``m`` times; a refined cell keeps the intersection of both answers, so refining never loses
anything and ``steps = 1`` without refinement is the paper's graph exactly.

`refine_edges` refines adaptively: each round takes up to ``batch`` cells, in this order: the cells of the last
P2 set (the fixed point), the P1 frontier (inconclusive on-runway cells next to safe ones), then the cells of
the earlier P2 sets, latest first; each goes one level deeper; a cell whose last refinement changed nothing is
settled; until no cell is left or the time budget is spent. The verifier comes in as
``bounds_fn(lower, upper) -> (phi_min, phi_max)`` over (K, 2) state boxes (each with the latent box), so this
module stays free of it. A state leaves the runway when |p| > 10 m.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from verigan._errors import ProblemError
from verigan._typing import Array, BoolArray, IntArray
from verigan.reach import p1, p2
from verigan.reach.cells import RUNWAY_HALF_WIDTH, ControlTable, Grid, Partition
from verigan.reach.dynamics import corner_step
from verigan.reach.successors import GRID_EXITS, SuccessorGraph, from_table

METHODS = ("paper", "subcell", "unrolled")
"""``paper``: the paper's one-step graph; ``subcell``: one-step edges from refined sub-cells; ``unrolled``:
``m``-step edges without snapping in between."""

INTERMEDIATE_MARGIN = 1e-9
"""Outward widening (m, degrees) of every intermediate box before its steering bounds are computed: covers the
difference between the floating-point corner trajectories and exact arithmetic (tens of ulps) many times."""

MAX_EDGES = 2e8
"""Most successors an m-step graph may hold (about 16 bytes each while it is built)."""

AUTO_GRAPH_LEVEL = 2
"""The finest sub-cell graph `refine_edges` tries when not told (4 × 4 nodes per cell)."""

BoundsFn = Callable[[Array, Array], tuple[Array, Array]]


class TooManyEdges(ProblemError):
    """An m-step graph would hold more than `MAX_EDGES` successors."""


@dataclass(frozen=True, eq=False)
class Edges:
    """``steps``-step successor sets of every cell of the base grid.

    Attributes:
        graph: the edges (``unknown``: may reach any cell; ``exits_p``/``exits_theta``: the last box reaches
            past the grid).
        may_fail: (C,) some state of the cell may fail within the edge before landing in a cell: it leaves
            the runway at an intermediate step, its last box leaves the grid in p (or in θ with
            ``grid_exit="fail"``), or its bounds are unusable. Landing on an off-runway cell is the graph's job.
        level: (C,) the refinement level of each cell (−1: the composed paper graph, sub-cells 2^L × 2^L).
        steps: control steps per edge.
    """

    graph: SuccessorGraph
    may_fail: BoolArray
    level: IntArray
    steps: int


@dataclass(frozen=True, eq=False)
class Outcome:
    """What `refine_edges` found.

    Attributes:
        edges: the final edges.
        p1: the P1 verdict on them; p2: the reachable sets, entry t at control step ``steps · t``.
        rounds: refinement rounds done; boxes: steering bounds asked of ``bounds_fn``.
        history: per round (after it): (P2 fixed-point size or −1, P1 safe on-runway count, cells refined),
            counted on the base grid.
        stopped: why the refinement stopped: "settled" (nothing left to refine) or "budget".
        level: (C,) the deepest refinement level per cell of the base grid (−1: the composed base graph);
        may_fail: (C,) some state of the cell may fail within an edge (`Edges.may_fail`), on the base grid.
        graph_level: the graph's nodes were sub-cells 2^graph_level per side (`refine_edges`).
        pieces: the (heading, steering) pieces each last step was taken in (`split_step`).
        sets_level: P2's sets also propagated on sub-cells 2^sets_level per side (`sub_cell_sets`), or None.
    """

    edges: Edges
    p1: p1.P1Result
    p2: p2.P2Result
    rounds: int
    boxes: int
    history: list = field(default_factory=list)
    stopped: str = "settled"
    level: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    may_fail: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    graph_level: int = 0
    pieces: tuple[int, int] = (1, 1)
    sets_level: int | None = None


def step_boxes(lower: Array, upper: Array, phi_min: Array, phi_max: Array) -> tuple[Array, Array, BoolArray]:
    """The corner-rule box one control step later, for any box (not only cells); never raises.

    The same floating-point operations as `verigan.reach.dynamics.successor_boxes` (so results are bit for bit
    the same where both apply), but a box whose bounds are not finite, reach |φ| ≥ 90°, or whose corner
    headings leave (−90°, 90°) during the step is marked invalid (NaN box) instead of stopping everything.

    Returns:
        next_lower, next_upper: (K, 2); valid: (K,).
    """
    valid = np.isfinite(phi_min) & np.isfinite(phi_max) & np.isfinite(lower).all(1) & np.isfinite(upper).all(1)
    valid &= (np.abs(np.where(valid, phi_min, 0.0)) < 90.0) & (np.abs(np.where(valid, phi_max, 0.0)) < 90.0)
    idx = np.flatnonzero(valid)
    (p_lo, t_lo), (p_hi, t_hi), worst = corner_step(lower[idx], upper[idx], phi_min[idx], phi_max[idx])
    ok = worst < 90.0
    valid[idx[~ok]] = False
    next_lower = np.full(lower.shape, np.nan)
    next_upper = np.full(upper.shape, np.nan)
    keep = idx[ok]
    next_lower[keep] = np.stack([p_lo[ok], t_lo[ok]], axis=1)
    next_upper[keep] = np.stack([p_hi[ok], t_hi[ok]], axis=1)
    return next_lower, next_upper, valid


def split_step(
    lower: Array, upper: Array, phi_min: Array, phi_max: Array, pieces: tuple[int, int]
) -> tuple[Array, Array, BoolArray, IntArray]:
    """`step_boxes` of each box with its heading range split into ``pieces[0]`` and its steering interval into
    ``pieces[1]`` equal parts: the boxes of the ``pieces[0] · pieces[1]`` pieces of each box (no network call).

    Why: the state after a step is increasing in θ and φ together (`verigan.reach.dynamics`), so one box over a
    wide steering interval is the hull of a thin sheared set; the pieces' boxes follow that set, and their union
    tends to the exact one-step image of the box × [φ_min, φ_max] as the pieces shrink. Sound: φ is held for the
    whole step, so each trajectory has one φ, in one piece, and starts in one heading piece; the pieces' edges
    are the box's ends plus its width times exact fractions, neighbours sharing their edges (as `subcells`).
    A piece that breaks the corner rule's conditions makes its whole box invalid.

    Returns:
        next_lower, next_upper: (K · P, 2), P = pieces[0] · pieces[1], piece ``j`` of box ``i`` at ``i · P + j``;
        valid: (K,) every piece of the box is valid; owner: (K · P,) the box of each piece.
    """
    n_t, n_f = pieces
    if n_t < 1 or n_f < 1:
        raise ProblemError(f"dynamics pieces {pieces}: each must be ≥ 1")
    k = lower.shape[0]
    per = n_t * n_f
    b, c = np.divmod(np.arange(per), n_f)
    t_edges, f_edges = _edges(lower[:, 1], upper[:, 1], n_t), _edges(phi_min, phi_max, n_f)
    t_lo, t_hi = t_edges[:, :-1], t_edges[:, 1:]
    f_lo, f_hi = f_edges[:, :-1], f_edges[:, 1:]
    lo = np.empty((k, per, 2))
    hi = np.empty((k, per, 2))
    lo[:, :, 0], hi[:, :, 0] = lower[:, None, 0], upper[:, None, 0]
    lo[:, :, 1], hi[:, :, 1] = t_lo[:, b], t_hi[:, b]
    n_lo, n_hi, ok = step_boxes(lo.reshape(-1, 2), hi.reshape(-1, 2), f_lo[:, c].ravel(), f_hi[:, c].ravel())
    owner = np.repeat(np.arange(k, dtype=np.int64), per)
    valid = np.asarray(ok.reshape(k, per).all(axis=1), dtype=bool)
    return n_lo, n_hi, valid, owner


def _edges(lo: Array, hi: Array, n: int) -> Array:
    """(K, n + 1) the ends of n equal parts of each interval [lo, hi]: the lower end plus the width times an exact
    fraction, the outer ends the interval's own, so neighbouring parts share their ends exactly and a part of
    level L + 1 lies inside its parent of level L. Non-finite ends stay as they are (the step marks them)."""
    frac = np.arange(n + 1) / n
    with np.errstate(invalid="ignore"):
        edges = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
    edges[:, 0], edges[:, -1] = lo, hi
    return edges


def subcells(lower: Array, upper: Array, level: int) -> tuple[Array, Array]:
    """Split each box (C, 2) into 2^level × 2^level equal sub-boxes: (C, 4^level, 2) lower and upper.

    Sub-box ``a · 2^level + b`` is the a-th in p and the b-th in θ; its edges are `_edges`' (shared exactly by
    neighbours, the outer ones the box's own, inside its parent one level up).
    """
    k = 1 << level
    e_p, e_t = _edges(lower[:, 0], upper[:, 0], k), _edges(lower[:, 1], upper[:, 1], k)
    a, b = np.divmod(np.arange(k * k), k)
    sub_lo = np.stack([e_p[:, a], e_t[:, b]], axis=2)
    sub_hi = np.stack([e_p[:, a + 1], e_t[:, b + 1]], axis=2)
    return sub_lo, sub_hi


def parent_index(level: int) -> IntArray:
    """(4^level,) the index, one level up, of the parent of each sub-box of `subcells` (level ≥ 1)."""
    k = 1 << level
    a, b = np.divmod(np.arange(k * k), k)
    return (a // 2) * (k // 2) + b // 2


def table_hull(grid: Grid, phi_min: Array, phi_max: Array, lower: Array, upper: Array) -> tuple[Array, Array]:
    """Sound steering bounds of boxes from a per-cell table: the hull over the grid cells each box touches.

    ``phi_min``/``phi_max`` are (n_p·n_θ,) in the grid's flat order. A box not inside the grid's domain gets
    (−inf, inf); so does one touching a cell without bounds (NaN).
    """
    n = lower.shape[0]
    out_lo, out_hi = np.full(n, -np.inf), np.full(n, np.inf)
    dom_lo, dom_hi = grid.domain
    finite = np.asarray(np.isfinite(lower).all(1) & np.isfinite(upper).all(1))
    inside = np.flatnonzero(
        finite
        & (np.where(finite[:, None], lower, 0.0) >= dom_lo).all(1)
        & (np.where(finite[:, None], upper, 0.0) <= dom_hi).all(1)
    )
    if inside.size == 0:
        return out_lo, out_hi
    r_lo, r_hi = grid.index_ranges(lower[inside], upper[inside])
    tmin = phi_min.reshape(grid.shape)
    tmax = phi_max.reshape(grid.shape)
    lo_acc, hi_acc = np.full(inside.size, np.inf), np.full(inside.size, -np.inf)
    span = r_hi - r_lo
    for dp in range(int(span[:, 0].max()) + 1):
        for dt in range(int(span[:, 1].max()) + 1):
            m = (dp <= span[:, 0]) & (dt <= span[:, 1])
            ip, it = r_lo[m, 0] + dp, r_lo[m, 1] + dt
            lo_acc[m] = np.minimum(lo_acc[m], np.where(np.isnan(tmin[ip, it]), -np.inf, tmin[ip, it]))
            hi_acc[m] = np.maximum(hi_acc[m], np.where(np.isnan(tmax[ip, it]), np.inf, tmax[ip, it]))
    out_lo[inside], out_hi[inside] = lo_acc, hi_acc
    return out_lo, out_hi


def touched_ranges(
    grid: Grid, lower: Array, upper: Array, *, grid_exit: str = "clamp"
) -> tuple[IntArray, IntArray, BoolArray]:
    """The inclusive index ranges (K, 2) of the grid cells each finite box touches (closed overlaps, clamped as
    the paper; with ``grid_exit="fail"`` a box wholly past the grid touches nothing: an empty range, hi < lo),
    and where each box reaches past the grid's outer edges ((K, 2), per dimension)."""
    dom_lo, dom_hi = grid.domain
    exits = np.asarray((lower < dom_lo) | (upper > dom_hi))
    r_lo, r_hi = grid.index_ranges(lower, upper)
    if grid_exit == "fail":  # plain closed overlap: a box wholly past the grid touches nothing in that dimension
        gone = ~((upper >= dom_lo) & (lower <= dom_hi)).all(axis=1)
        r_hi[gone] = r_lo[gone] - 1
    return r_lo, r_hi, exits


def touched_cells(
    grid: Grid, lower: Array, upper: Array, owner: IntArray, n_cells: int, *, grid_exit: str = "clamp"
) -> tuple[sp.csr_array, BoolArray, BoolArray]:
    """The union, per owner cell, of the grid cells the boxes touch (closed overlaps, clamped as the paper).

    Arguments:
        lower, upper: (K, 2) finite boxes; owner: (K,) the cell each box belongs to (< ``n_cells``).

    Returns:
        touched: (n_cells, n_p·n_θ) boolean CSR; exits_p, exits_theta: (n_cells,) some box of the owner reaches
        past the grid's outer edges.
    """
    r_lo, r_hi, exits = touched_ranges(grid, lower, upper, grid_exit=grid_exit)
    n_p = np.maximum(r_hi[:, 0] - r_lo[:, 0] + 1, 0)
    n_t = np.maximum(r_hi[:, 1] - r_lo[:, 1] + 1, 0)
    counts = n_p * n_t
    rows = np.repeat(owner, counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    n_t_rep = np.repeat(n_t, counts)
    ip = np.repeat(r_lo[:, 0], counts) + offset // n_t_rep
    it = np.repeat(r_lo[:, 1], counts) + offset % n_t_rep
    cols = ip * grid.shape[1] + it
    data = np.ones(rows.size, dtype=bool)
    touched = sp.csr_array((data, (rows, cols)), shape=(n_cells, grid.n_cells))
    touched.sum_duplicates()
    touched.data[:] = True
    exits_p = np.bincount(owner[exits[:, 0]], minlength=n_cells) > 0
    exits_theta = np.bincount(owner[exits[:, 1]], minlength=n_cells) > 0
    return touched, exits_p, exits_theta


def split_graph(
    table: ControlTable, pieces: tuple[int, int], *, grid_exit: str = "clamp", margin: float = 0.0
) -> SuccessorGraph:
    """The one-step successor graph of a table with each cell's step taken in pieces (`split_step`): the cells
    touched by some piece's box (the paper's closed, clamped overlaps). With ``(1, 1)`` it is the paper's graph
    (`verigan.reach.successors.from_table`); cells without usable bounds are unknown."""
    part = table.partition
    idx = np.flatnonzero(~table.unknown())
    n_lo, n_hi, valid, piece = split_step(part.lower[idx], part.upper[idx], table.phi_min[idx], table.phi_max[idx],
                                          pieces)  # fmt: skip
    keep = valid[piece]
    touched, ex_p, ex_t = touched_cells(
        part.grid, n_lo[keep] - margin, n_hi[keep] + margin, idx[piece[keep]], part.n_cells, grid_exit=grid_exit
    )
    unknown = np.ones(part.n_cells, dtype=bool)
    unknown[idx[valid]] = False
    return _graph(touched, unknown, ex_p, ex_t, grid_exit)


def base_edges(
    table: ControlTable, steps: int, *, grid_exit: str = "clamp", margin: float = 0.0, pieces: tuple[int, int] = (1, 1)
) -> Edges:
    """The one-step graph composed ``steps`` times (no refinement): the edges every cell starts from; the
    paper's graph, or with ``pieces`` its steps taken in pieces (`split_graph`, no network call).

    A cell may fail within the edge when a path of fewer than ``steps`` one-step edges from it (the empty path
    included) reaches a cell that fails by itself (off the runway, unknown, or leaving the grid:
    `verigan.reach.p1.failure_sources`); it may reach anywhere when such a path reaches an unknown cell, and its
    last box leaves the grid when such a path reaches a cell whose box does.
    """
    if steps < 1:
        raise ProblemError(f"steps per edge {steps}: must be ≥ 1")
    if pieces == (1, 1):
        one = from_table(table, grid_exit=grid_exit, margin=margin)
    else:
        one = split_graph(table, pieces, grid_exit=grid_exit, margin=margin)
    adjacency = one.matrix().astype(np.int64)
    n = max(one.n_cells, 1)
    expected = one.n_edges * (one.n_edges / n) ** (steps - 1)
    if expected > MAX_EDGES:
        raise TooManyEdges(
            f"{steps}-step edges over {one.n_cells} cells would hold about {expected:.2g} successors "
            f"(more than {MAX_EDGES:.0e})",
            hint="lower the sub-cell graph level (graph_level) or the steps per edge",
        )
    fail = p1.failure_sources(one, table.partition.off_runway())
    unknown, ex_p, ex_t = one.unknown.copy(), one.exits_p.copy(), one.exits_theta.copy()
    reach = adjacency
    for _ in range(steps - 1):
        fail = fail | ((adjacency @ fail.astype(np.int64)) > 0)
        unknown = unknown | ((adjacency @ unknown.astype(np.int64)) > 0)
        ex_p = ex_p | ((adjacency @ ex_p.astype(np.int64)) > 0)
        ex_t = ex_t | ((adjacency @ ex_t.astype(np.int64)) > 0)
        reach = reach @ adjacency
        reach.data[:] = 1
    graph = _graph(reach.astype(bool), unknown, ex_p, ex_t, grid_exit)
    return Edges(graph, fail, np.full(graph.n_cells, -1, dtype=np.int64), steps)


def _graph(matrix, unknown: BoolArray, exits_p: BoolArray, exits_theta: BoolArray, grid_exit: str) -> SuccessorGraph:
    """A `SuccessorGraph` from a boolean (C, C) matrix; unknown rows list no successors (their flag says all)."""
    m = sp.csr_array(matrix)
    m.sort_indices()
    counts = np.where(unknown, 0, np.diff(m.indptr))
    indices = np.asarray(m.indices, dtype=np.int64)[~np.repeat(unknown, np.diff(m.indptr))]
    indptr = np.zeros(m.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    return SuccessorGraph(indptr, indices, unknown.copy(), exits_p.copy(), exits_theta.copy(), grid_exit)


def solve(edges: Edges, off_runway: BoolArray, initial: BoolArray, *, max_steps: int) -> tuple:
    """P1 and P2 on ``steps``-step edges: (P1Result, P2Result); P2's entry t is at control step steps · t."""
    r1 = p1.solve(edges.graph, off_runway | edges.may_fail)
    r1 = p1.P1Result(r1.safe, r1.failing, off_runway.copy())
    r2 = p2.solve(edges.graph, initial, max_steps=-(-max_steps // edges.steps))
    return r1, r2


def cell_edges(
    grid: Grid,
    table: ControlTable,
    cells: IntArray,
    level: int,
    steps: int,
    bounds_fn: BoundsFn,
    *,
    parents: dict | None = None,
    grid_exit: str = "clamp",
    margin: float = 0.0,
    pieces: tuple[int, int] = (1, 1),
) -> tuple[sp.csr_array, BoolArray, BoolArray, BoolArray, BoolArray, dict, int]:
    """Unrolled ``steps``-step successors of some cells from their level-``level`` sub-cells.

    Arguments:
        cells: (S,) base-grid cells; level: sub-cells 2^level per side; steps: control steps per edge.
        bounds_fn: steering bounds over (K, 2) state boxes (with the latent box), sound.
        parents: cell -> list over k of (lo, hi) bounds of the sub-cells' k-th boxes one level up (or the
            cell's own boxes at level 0), intersected into this level's.
        pieces: the last step of each box is taken in (heading, steering) pieces (`split_step`).

    Returns:
        touched (S, C) boolean CSR, exits_p, exits_theta, may_fail, unknown ((S,) each), the bounds per cell
        per k at this level (for the next level), and the number of boxes given to ``bounds_fn``.
    """
    s, per = cells.size, 1 << (2 * level)
    part = table.partition
    lo, hi = subcells(part.lower[cells], part.upper[cells], level)
    lo, hi = lo.reshape(-1, 2), hi.reshape(-1, 2)
    owner = np.repeat(np.arange(s), per)
    phi_lo_t = np.repeat(table.phi_min[cells], per)
    phi_hi_t = np.repeat(table.phi_max[cells], per)
    up = parent_index(level) if level > 0 else None
    asked = 0
    mine: dict = {int(c): [] for c in cells}
    valid = np.ones(lo.shape[0], dtype=bool)
    fails = np.zeros(lo.shape[0], dtype=bool)
    for k in range(steps):
        if k == 0:
            f_lo, f_hi = phi_lo_t, phi_hi_t
            if level > 0:
                g_lo, g_hi = bounds_fn(lo, hi)
                asked += lo.shape[0]
                f_lo, f_hi = np.fmax(f_lo, g_lo), np.fmin(f_hi, g_hi)
        else:
            f_lo, f_hi = table_hull(grid, table.phi_min, table.phi_max, lo, hi)
            use = np.flatnonzero(valid)
            g_lo, g_hi = np.full(lo.shape[0], np.nan), np.full(lo.shape[0], np.nan)
            if use.size:
                g_lo[use], g_hi[use] = bounds_fn(lo[use], hi[use])
                asked += use.size
            f_lo, f_hi = np.fmax(f_lo, g_lo), np.fmin(f_hi, g_hi)
        if parents is not None:
            pl = np.concatenate([parents[int(c)][k][0] for c in cells]).reshape(s, -1)
            ph = np.concatenate([parents[int(c)][k][1] for c in cells]).reshape(s, -1)
            if up is not None:
                pl, ph = pl[:, up], ph[:, up]
            f_lo, f_hi = np.fmax(f_lo, pl.ravel()), np.fmin(f_hi, ph.ravel())
        bad = ~(f_lo <= f_hi)
        if (bad & valid & np.isfinite(f_lo) & np.isfinite(f_hi)).any():
            k_bad = int(np.flatnonzero(bad & valid)[0])
            raise ProblemError(
                f"steering bounds [{f_lo[k_bad]:g}, {f_hi[k_bad]:g}]° of the box p ∈ [{lo[k_bad, 0]:g}, "
                f"{hi[k_bad, 0]:g}] m, θ ∈ [{lo[k_bad, 1]:g}, {hi[k_bad, 1]:g}]° are empty: some bound is unsound"
            )
        for j, c in enumerate(cells):
            mine[int(c)].append((f_lo[j * per : (j + 1) * per].copy(), f_hi[j * per : (j + 1) * per].copy()))
        last = k == steps - 1
        if last and pieces != (1, 1):  # the last box is only snapped: its pieces follow the image more closely
            n_lo, n_hi, ok, piece = split_step(lo, hi, f_lo, f_hi, pieces)
        else:
            n_lo, n_hi, ok = step_boxes(lo, hi, f_lo, f_hi)
            piece = np.arange(lo.shape[0])
        valid &= ok
        widen = margin if last else margin + INTERMEDIATE_MARGIN
        n_lo, n_hi = n_lo - widen, n_hi + widen
        if not last:
            p_lo = np.where(valid, n_lo[:, 0], 0.0)
            p_hi = np.where(valid, n_hi[:, 0], 0.0)
            fails |= valid & ((p_lo < -RUNWAY_HALF_WIDTH) | (p_hi > RUNWAY_HALF_WIDTH))
            lo, hi = np.where(valid[:, None], n_lo, lo), np.where(valid[:, None], n_hi, hi)
    unknown = np.bincount(owner[~valid], minlength=s) > 0
    may_fail = (np.bincount(owner[fails], minlength=s) > 0) | unknown
    landed = (valid & ~unknown[owner])[piece]
    touched, ex_p, ex_t = touched_cells(grid, n_lo[landed], n_hi[landed], owner[piece[landed]], s, grid_exit=grid_exit)
    may_fail |= ex_p | (ex_t if grid_exit == "fail" else False)
    return touched, ex_p, ex_t, may_fail, unknown, mine, asked


def subdivide(table: ControlTable, level: int) -> tuple[ControlTable, IntArray]:
    """The table on the grid with every cell split into 2^level × 2^level sub-cells, each with its cell's
    steering bounds (sound: a sub-cell's states are its cell's), and the base cell of each sub-cell.

    The sub-cells' edges are `_edges`' within each cell, so the outer edges and every base edge are kept exactly."""
    grid = table.partition.grid
    if level == 0:
        return table, np.arange(grid.n_cells)
    k = 1 << level

    def finer(e: Array) -> Array:
        return np.append(_edges(e[:-1], e[1:], k)[:, :-1].ravel(), e[-1])

    fine = Grid(finer(grid.p_edges), finer(grid.theta_edges))
    ip, it = np.divmod(np.arange(fine.n_cells), fine.shape[1])
    base = (ip // k) * grid.shape[1] + it // k
    part = Partition.from_grid(fine)
    return ControlTable(
        part, table.phi_min[base], table.phi_max[base], table.gap_min[base], table.gap_max[base],
        table.converged[base],
    ), base  # fmt: skip


def project(outcome: Outcome, base: IntArray, n_base: int, off_runway: BoolArray) -> Outcome:
    """An `Outcome` on a subdivided grid (`subdivide`) read on the base grid: a cell is reached at step t when
    one of its sub-cells is, safe when all of its sub-cells are; ``level`` is the deepest of its sub-cells'."""

    def any_(x: BoolArray) -> BoolArray:
        return _any_per_cell(base, x, n_base)

    r1, r2 = outcome.p1, outcome.p2
    safe = ~any_(~r1.safe)
    p1r = p1.P1Result(safe, any_(r1.failing), off_runway.copy())
    reach = np.stack([any_(r) for r in r2.reach])
    p2r = p2.P2Result(reach, r2.converged_step, r2.left_grid, r2.reached_unknown)
    level = np.full(n_base, -1, dtype=np.int64)
    np.maximum.at(level, base, outcome.level)
    return dataclasses.replace(outcome, p1=p1r, p2=p2r, level=level, may_fail=any_(outcome.may_fail))


def sub_cell_sets(
    table: ControlTable, initial: BoolArray, level: int, *, max_steps: int, pieces: tuple[int, int] = (1, 1),
    grid_exit: str = "clamp", margin: float = 0.0,
) -> p2.P2Result:  # fmt: skip
    """P2 on the sub-cell grid of ``level`` (`subdivide`: each sub-cell with its cell's bounds) by propagating the
    sets themselves, read on the base grid (`project`'s rule: a cell is reached when one of its sub-cells is).

    Why: the graph of a fine level is too large to build (every sub-cell with its successors), but P2 only needs
    the successors of the sub-cells its sets reach, each computed once (``pieces`` as `split_graph`), and a set's
    successors are marked in one pass (a 2-D difference array over the touched index ranges). The sets are
    those `verigan.reach.p2.solve` gives on `split_graph` of the subdivided table, without the graph.
    """
    fine, base = subdivide(table, level)
    part = fine.partition
    grid, n, per = part.grid, part.n_cells, pieces[0] * pieces[1]
    slot = np.full(n, -1, dtype=np.int64)  # row of each sub-cell's successor ranges, once computed
    usable = np.zeros(n, dtype=bool)
    leaves = np.zeros(n, dtype=bool)
    r_lo = np.zeros((0, per, 2), dtype=np.int32)
    r_hi = np.zeros((0, per, 2), dtype=np.int32)
    sets = [np.asarray(initial, dtype=bool)[base]]
    converged = -1
    for t in range(max_steps):
        current = sets[-1]
        new = np.flatnonzero(current & (slot < 0))
        if new.size:
            # (split_step marks a sub-cell without finite bounds invalid, as `split_graph` makes it unknown)
            n_lo, n_hi, valid, owner = split_step(part.lower[new], part.upper[new], fine.phi_min[new],
                                                  fine.phi_max[new], pieces)  # fmt: skip
            usable[new[valid]] = True
            good = valid[owner]
            n_lo, n_hi = np.where(good[:, None], n_lo - margin, 0.0), np.where(good[:, None], n_hi + margin, 0.0)
            lo, hi, exits = touched_ranges(grid, n_lo, n_hi, grid_exit=grid_exit)
            hi[~good] = lo[~good] - 1  # an invalid sub-cell's pieces touch nothing (it is unusable: all cells)
            leaves[new] = np.bincount(owner, weights=exits.any(axis=1) & good, minlength=new.size) > 0
            slot[new] = r_lo.shape[0] + np.arange(new.size)
            r_lo = np.concatenate([r_lo, lo.reshape(-1, per, 2).astype(np.int32)])
            r_hi = np.concatenate([r_hi, hi.reshape(-1, per, 2).astype(np.int32)])
        if (current & ~usable).any():
            nxt = np.ones(n, dtype=bool)
        else:
            rows = slot[current]
            nxt = _mark(grid.shape, r_lo[rows].reshape(-1, 2), r_hi[rows].reshape(-1, 2))
        sets.append(nxt)
        if np.array_equal(nxt, current):
            converged = t
            break
    reach = np.stack(sets)
    n_base = table.partition.n_cells
    return p2.P2Result(
        np.stack([_any_per_cell(base, r, n_base) for r in reach]), converged, np.asarray((reach & leaves).any(axis=1)),
        np.asarray((reach & ~usable).any(axis=1)),
    )  # fmt: skip


def _mark(shape: tuple[int, int], lo: IntArray, hi: IntArray) -> BoolArray:
    """(n_p · n_θ,) the cells inside any of the inclusive index ranges ``[lo, hi]`` ((K, 2) each; empty where
    ``hi < lo``): +1/−1 at the ranges' corners of a difference array, summed along both axes."""
    n_p, n_t = shape
    w = n_t + 1
    size = (n_p + 1) * w
    keep = (hi >= lo).all(axis=1)
    lo, hi = lo[keep].astype(np.int64), hi[keep].astype(np.int64) + 1

    def at(a: IntArray, b: IntArray) -> IntArray:
        return np.bincount(a * w + b, minlength=size)

    d = at(lo[:, 0], lo[:, 1]) - at(hi[:, 0], lo[:, 1]) - at(lo[:, 0], hi[:, 1]) + at(hi[:, 0], hi[:, 1])
    return np.asarray(np.cumsum(np.cumsum(d.reshape(n_p + 1, w), axis=0), axis=1)[:n_p, :n_t] > 0).ravel()


def refine_edges(
    table: ControlTable,
    bounds_fn: BoundsFn,
    initial: BoolArray,
    *,
    graph_level: int | None = 0,
    sets_level: int | None = None,
    steps: int = 1,
    max_steps: int = 50,
    pieces: tuple[int, int] = (1, 1),
    grid_exit: str = "clamp",
    margin: float = 0.0,
    **kwargs,
) -> Outcome:
    """`refine_cells` on the graph whose nodes are the sub-cells of level ``graph_level`` (`subdivide`: each
    with its cell's bounds, refined further by the network where it pays), read on the base grid (`project`).

    Why: snapping a successor box to the cells it touches puts every state of those cells in the next set; on
    a finer graph the sets carry the sub-cells actually reached, which the base grid's cells cannot say. The
    initial sub-cells are those of the initial cells. ``graph_level = 0`` is `refine_cells` itself; None takes
    the finest level up to `AUTO_GRAPH_LEVEL` whose edges fit (`MAX_EDGES`), which `Outcome.graph_level` says.

    With ``sets_level`` finer than the graph, P2's sets are also propagated on that level's sub-cells (with the
    table's bounds: `sub_cell_sets`, no graph, no network call) and each set is the intersection of both
    (`both_sets`); P1 stays the graph's.
    """
    levels = [graph_level] if graph_level is not None else list(range(AUTO_GRAPH_LEVEL, -1, -1))
    for level in levels:
        try:
            out = _on_level(table, bounds_fn, initial, level, steps=steps, max_steps=max_steps, pieces=pieces,
                            grid_exit=grid_exit, margin=margin, **kwargs)  # fmt: skip
        except TooManyEdges:
            if level == levels[-1]:
                raise
            continue
        if sets_level is None or sets_level <= out.graph_level:
            return out
        finer = sub_cell_sets(table, initial, sets_level, max_steps=steps * -(-max_steps // steps), pieces=pieces,
                              grid_exit=grid_exit, margin=margin)  # fmt: skip
        return dataclasses.replace(out, p2=both_sets(out.p2, finer, steps), sets_level=sets_level)
    raise AssertionError("unreachable")


def both_sets(edges: p2.P2Result, finer: p2.P2Result, steps: int) -> p2.P2Result:
    """The reachable sets both sequences allow: entry t of ``edges`` (control step ``steps · t``) intersected with
    ``finer``'s set at that control step (each over-approximates every closed loop's state there, so the
    intersection does too); a sequence that converged keeps its fixed point afterwards. It converges where both
    have (the later of the two), and only then; flags: either sequence's."""

    def entry(r: p2.P2Result, t: int) -> int:
        return min(t, r.reach.shape[0] - 1)

    n = max(edges.reach.shape[0], -(-(finer.reach.shape[0] - 1) // steps) + 1)
    converged = -1
    if edges.converged_step >= 0 and finer.converged_step >= 0:
        converged = max(edges.converged_step, -(-finer.converged_step // steps))
        n = converged + 2
    pairs = [(entry(edges, t), entry(finer, steps * t)) for t in range(n)]
    return p2.P2Result(
        np.stack([edges.reach[a] & finer.reach[b] for a, b in pairs]), converged,
        np.array([edges.left_grid[a] | finer.left_grid[b] for a, b in pairs]),
        np.array([edges.reached_unknown[a] | finer.reached_unknown[b] for a, b in pairs]),
    )  # fmt: skip


def _on_level(table: ControlTable, bounds_fn: BoundsFn, initial: BoolArray, level: int, **kwargs) -> Outcome:
    if level == 0:
        return refine_cells(table, bounds_fn, initial, **kwargs)
    fine, base = subdivide(table, level)
    out = refine_cells(fine, bounds_fn, np.asarray(initial)[base], base=base, **kwargs)
    return dataclasses.replace(project(out, base, table.partition.n_cells, table.partition.off_runway()),
                               graph_level=level)  # fmt: skip


def refine_cells(
    table: ControlTable,
    bounds_fn: BoundsFn,
    initial: BoolArray,
    *,
    steps: int = 1,
    max_steps: int = 50,
    max_level: int = 3,
    grid_exit: str = "clamp",
    margin: float = 0.0,
    batch: int = 256,
    budget: float | None = None,
    clock: Callable[[], float] | None = None,
    progress: Callable[[dict], None] | None = None,
    pieces: tuple[int, int] = (1, 1),
    base: IntArray | None = None,
) -> Outcome:
    """Adaptive sub-cell / unrolled refinement of the successor graph until it settles or the budget is spent.

    Arguments:
        table: control bounds on the unrefined base grid (the paper's table).
        bounds_fn: sound steering bounds over (K, 2) state boxes with the latent box.
        initial: (C,) the P2 initial cells (`verigan.reach.p2.initial_set`).
        steps: control steps per edge (1: sub-cell successors, the ``subcell`` method).
        max_steps: P2 horizon in control steps (so ⌈max_steps / steps⌉ edges).
        max_level: deepest sub-cell level (2^max_level per side).
        batch: at most this many cells refined per round (in order of priority, each one level deeper).
        budget: seconds (by ``clock``); a round takes only as many cells as the last round's seconds per box say
            fit in half of what is left (the first round an eighth of ``batch``); None: no limit.
        progress: called with a dict of figures after every batch.
        pieces: (heading, steering) pieces of the last step of every edge, the base edges' included
            (`split_step`): a tighter snap at no network cost; (1, 1) starts from the paper's graph.

    Returns:
        The `Outcome`.
    """
    if grid_exit not in GRID_EXITS:
        raise ProblemError(f"grid_exit {grid_exit!r}: expected one of {', '.join(GRID_EXITS)}")
    part = table.partition
    grid = part.grid
    if part.n_cells != grid.n_cells:
        raise ProblemError("sub-cell and unrolled successors start from the unrefined grid")
    if clock is None:
        import time

        clock = time.perf_counter
    start = clock()
    off = part.off_runway()
    edges = base_edges(table, steps, grid_exit=grid_exit, margin=margin, pieces=pieces)
    base_unknown = edges.graph.unknown.copy()
    rows = sp.csr_array(edges.graph.matrix(), dtype=bool)  # each cell's successors; unknown rows empty
    unknown, ex_p, ex_t = base_unknown.copy(), edges.graph.exits_p.copy(), edges.graph.exits_theta.copy()
    may_fail, level = edges.may_fail.copy(), edges.level.copy()
    if steps == 1:
        level[:] = 0  # level 0 of one-step edges is the base graph itself
    settled = np.zeros(part.n_cells, dtype=bool)
    chains: dict = {}  # cell -> per step k, the (lo, hi) steering bounds of its sub-cells' k-th boxes
    r1, r2 = solve(edges, off, initial, max_steps=max_steps)
    history, rounds, asked, stopped, rate = [], 0, 0, "settled", 0.0
    while True:
        open_ = ~settled & (level < max_level)
        seen = ~open_
        order = []
        for g in _candidates(r1, r2, off, grid):
            pick = np.flatnonzero(g & ~seen)
            seen[pick] = True
            order.append(pick)
        chosen = np.concatenate(order)[:batch]
        if chosen.size == 0:
            break
        if budget is not None:
            # as many as half the budget left should allow at the last round's seconds per box (boxes found
            # stored cost nothing, so the average would promise too much), so that rounds shrink towards the end
            left = budget - (clock() - start)
            cost = np.cumsum(_boxes_per_cell(level[chosen] + 1, steps)) * rate
            fits = cost <= left / 2
            fits[0] |= cost[0] <= left
            chosen = chosen[fits] if asked else chosen[: max(1, batch // 8)]
            if left <= 0 or chosen.size == 0:
                stopped = "budget"
                break
        round_spent, round_asked = 0.0, 0
        n_changed = 0
        # each chosen cell goes one level deeper (grouped before any is refined: a cell refined to level L in this
        # round must not be taken again, to L + 1, by the next group)
        groups = [(int(new), chosen[level[chosen] == new - 1]) for new in np.unique(level[chosen] + 1)]
        for new_level, todo in groups:  # each in order of priority
            parents = None
            if new_level > 0:
                parents = {
                    int(c): chains.get(
                        int(c), [(table.phi_min[c : c + 1], table.phi_max[c : c + 1])] + _unbounded(steps - 1)
                    )
                    for c in todo
                }
            began = clock()
            touched, e_p, e_t, fail, unk, mine, n = cell_edges(
                grid,
                table,
                todo,
                new_level,
                steps,
                bounds_fn,
                parents=parents,
                grid_exit=grid_exit,
                margin=margin,
                pieces=pieces,
            )
            round_spent += clock() - began
            round_asked += n
            asked += n
            level[todo] = new_level
            settled[todo[unk]] = True  # no usable answer at this level: keep what the cell has
            ok = np.flatnonzero(~unk)
            cs = todo[ok]
            chains.update((c, mine[c]) for c in cs.tolist())
            was_unknown, old_row = unknown[cs], rows[cs]
            new_row = _rows_within(touched[ok], old_row, was_unknown)  # a known cell keeps only what both say
            new_fail = may_fail[cs] & fail[ok]
            changed = was_unknown | (np.diff(new_row.indptr) != np.diff(old_row.indptr)) | (new_fail != may_fail[cs])
            rows = _replace_rows(rows, cs, new_row)
            ex_p[cs] = np.where(was_unknown, e_p[ok], ex_p[cs] & e_p[ok])
            ex_t[cs] = np.where(was_unknown, e_t[ok], ex_t[cs] & e_t[ok])
            unknown[cs], may_fail[cs] = False, new_fail
            n_changed += int(changed.sum())
            settled[cs[~changed]] = True  # refining changed nothing: leave it
        if round_asked:
            rate = round_spent / round_asked
        todo = chosen
        edges = Edges(_graph(rows, unknown, ex_p, ex_t, grid_exit), may_fail.copy(), level.copy(), steps)
        r1, r2 = solve(edges, off, initial, max_steps=max_steps)
        rounds += 1
        fixed, safe_on = _counts(r1, r2, off, base)
        history.append((fixed, safe_on, int(todo.size)))
        if progress is not None:
            progress(
                dict(round=rounds, level=int(level[chosen].max()), cells=int(todo.size), changed=n_changed, boxes=asked,
                     p2_cells=fixed, p2_step=int(r2.converged_step), p1_safe=safe_on, seconds=clock() - start)
            )  # fmt: skip
    return Outcome(edges, r1, r2, rounds, asked, history, stopped, edges.level, edges.may_fail, pieces=pieces)


def _counts(r1, r2, off: BoolArray, base: IntArray | None) -> tuple[int, int]:
    """(P2 fixed-point cells or −1, P1 safe on-runway cells), on the base grid when ``base`` maps sub-cells."""
    last, safe_on = r2.reach[-1], r1.safe & ~off
    if base is not None:
        n = int(base.max()) + 1
        last = _any_per_cell(base, last, n)
        safe_on = ~_any_per_cell(base, ~safe_on, n)
    return (int(last.sum()) if r2.converged_step >= 0 else -1), int(safe_on.sum())


def _any_per_cell(base: IntArray, x: BoolArray, n: int) -> BoolArray:
    """(n,) whether any sub-cell of each base cell has ``x`` (``base``: the base cell of each sub-cell)."""
    return np.bincount(base, weights=x, minlength=n) > 0


def _boxes_per_cell(level: IntArray, steps: int) -> IntArray:
    """Boxes `cell_edges` asks of ``bounds_fn`` per cell at each level (level 0 of one step asks none)."""
    per = np.left_shift(1, 2 * np.maximum(level, 0))
    return per * steps - np.where(level == 0, per, 0)


def _unbounded(n: int) -> list:
    return [(np.array([-np.inf]), np.array([np.inf]))] * n


def _rows_within(touched: sp.csr_array, old: sp.csr_array, was_unknown: BoolArray) -> sp.csr_array:
    """Per row: the cells ``touched`` (a new answer) that the ``old`` row also lists, or all of them where the
    row was unknown (no old answer): two sound successor sets, so their intersection is one."""
    both = sp.csr_array(touched.multiply(old), dtype=bool)
    fresh = _diagonal(was_unknown) @ touched.astype(np.int8)
    out = sp.csr_array(both + fresh, dtype=bool)
    out.eliminate_zeros()
    return out


def _replace_rows(matrix: sp.csr_array, which: IntArray, rows: sp.csr_array) -> sp.csr_array:
    """``matrix`` with its rows ``which`` replaced by ``rows`` (one per entry of ``which``)."""
    n = matrix.shape[0]
    keep = np.ones(n, dtype=bool)
    keep[which] = False
    place = sp.csr_array((np.ones(which.size, dtype=np.int8), (which, np.arange(which.size))), shape=(n, which.size))
    out = sp.csr_array(_diagonal(keep) @ matrix.astype(np.int8) + place @ rows.astype(np.int8), dtype=bool)
    out.eliminate_zeros()
    return out


def _diagonal(x: BoolArray) -> sp.csr_array:
    """The diagonal 0/1 matrix of ``x`` (int8): multiplying by it keeps the rows where ``x`` holds."""
    n = x.size
    return sp.csr_array((x.astype(np.int8), (np.arange(n), np.arange(n))), shape=(n, n))


def _candidates(r1, r2, off: BoolArray, grid: Grid) -> list[BoolArray]:
    """Groups of cells worth refining, most useful first: the last P2 set (the fixed point when converged),
    the P1 frontier (inconclusive on-runway cells next to a safe one), then the earlier P2 sets, latest first."""
    shape = grid.shape
    safe = r1.safe.reshape(shape)
    near = np.zeros(shape, dtype=bool)
    padded = np.pad(safe, 1)
    for dp in (-1, 0, 1):
        for dt in (-1, 0, 1):
            near |= padded[1 + dp : 1 + dp + shape[0], 1 + dt : 1 + dt + shape[1]]
    frontier = (~safe & near).ravel() & ~off
    return [r2.reach[-1], frontier, *(r2.reach[t] for t in range(r2.reach.shape[0] - 2, -1, -1))]
