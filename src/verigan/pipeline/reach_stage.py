"""The reachability stage: P1 and P2 from the control table (`verigan.reach.analysis`, the route `verigan
reach` takes), with the problem's own dynamics when it has one, or refined with the network
(`verigan.reach.multistep`)."""

from __future__ import annotations

import math
import time

import numpy as np

from verigan._errors import ProblemError, VeriganError
from verigan.pipeline.problem import Problem, load_dynamics
from verigan.pipeline.store import write_npz_atomic
from verigan.reach import analysis, multistep, p2, successors
from verigan.reach.analysis import ReachResult, RefinedReach


def reachability(problem: Problem, table) -> ReachResult:
    """P1 and P2 from a control table (`verigan.reach.analysis`, ``verigan run`` and ``verigan reach`` alike): the
    failure cells are those not inside the problem's safe box; the dynamics is the taxi model or the problem's
    own function."""
    part = table.partition
    grid_exit = problem.settings.grid_exit
    unusable = None
    if problem.taxi:
        graph, unusable = analysis.taxi_graph(table, grid_exit=grid_exit, margin=problem.reach.margin)
    else:
        lo, hi = user_successor_boxes(problem, part.lower, part.upper, table.phi_min, table.phi_max)
        graph = successors.successor_graph(part, lo, hi, grid_exit=grid_exit)
    failure = part.failure(problem.safe_lower, problem.safe_upper)
    return analysis.solve(
        graph, part, failure, problem.initial_lower, problem.initial_upper, max_steps=problem.max_steps,
        unusable=unusable,
    )  # fmt: skip


def refined_reachability(problem: Problem, table, paper: ReachResult, bounds_fn, progress=None) -> RefinedReach:
    """P1 and P2 by `verigan.reach.multistep.refine_edges` as ``problem.reach`` says (the one caller of it):
    sub-cell or unrolled edges refined with the network; the paper's verdicts stay beside them (``paper``).

    ``bounds_fn`` is a `verigan.pipeline.box_bounds.StoredBounds` of the control network; the refinement asks it
    with ``problem.reach.search`` (the table's search when None). ``progress`` gets refine_edges' dict per round.
    """
    rs, s = problem.reach, problem.settings
    steps = rs.steps_per_edge if rs.method == "unrolled" else 1
    usable = analysis.unknown_where(table, paper.unusable)  # the cells `reachability` found unusable
    init = p2.initial_set(usable.partition, problem.initial_lower, problem.initial_upper, grid_exit=s.grid_exit)
    bounds_fn.search = s.search if rs.search is None else rs.search
    computed, start = bounds_fn.computed, time.perf_counter()
    out = multistep.refine_edges(
        usable, bounds_fn, init, steps=steps, max_steps=problem.max_steps, max_level=rs.max_level,
        grid_exit=s.grid_exit, margin=rs.margin, batch=rs.batch, budget=None if math.isinf(rs.budget) else rs.budget,
        graph_level=rs.graph_level, pieces=rs.pieces, sets_level=rs.sets_level, progress=progress,
    )  # fmt: skip
    seconds = time.perf_counter() - start
    return RefinedReach(
        out.edges.graph, out.p1, out.p2, paper.failure, paper.unusable, paper, out, rs.method, steps,
        bounds_fn.computed - computed, seconds,
    )  # fmt: skip


def user_successor_boxes(problem: Problem, lower, upper, phi_min, phi_max):
    """Call the problem's dynamics function on the cells with bounds (NaN rows for the rest); check it."""
    fn = load_dynamics(problem.dynamics, source=problem.source)
    known = np.isfinite(phi_min) & np.isfinite(phi_max)
    idx = np.flatnonzero(known)
    out_lo = np.full(lower.shape, np.nan)
    out_hi = np.full(upper.shape, np.nan)
    if idx.size == 0:
        return out_lo, out_hi
    where = f"{problem.source}: dynamics {problem.dynamics!r}"
    try:
        result = fn(lower[idx].copy(), upper[idx].copy(), phi_min[idx].copy(), phi_max[idx].copy())
    except VeriganError:
        raise
    except Exception as e:  # noqa: BLE001 - user code
        raise ProblemError(f"{where}: raised {type(e).__name__}: {e}") from None
    if not (isinstance(result, tuple) and len(result) == 2):
        raise ProblemError(f"{where}: must return (lower (C, 2), upper (C, 2)), got {type(result).__name__}")
    lo, hi = (np.asarray(a, dtype=np.float64) for a in result)
    if lo.shape != (idx.size, 2) or hi.shape != (idx.size, 2):
        raise ProblemError(f"{where}: returned shapes {lo.shape} and {hi.shape}, expected ({idx.size}, 2) each")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
        raise ProblemError(f"{where}: returned boxes that are not finite or have lower > upper")
    out_lo[idx], out_hi[idx] = lo, hi
    return out_lo, out_hi


def save_reach(path, problem: Problem, result: ReachResult) -> None:
    """Write a `verigan.reach.analysis.ReachResult` as a ``reach.npz`` (`verigan.reach.analysis.reach_arrays`,
    the layout of ``verigan reach``)."""
    from verigan.reach.cells import Grid

    init = (problem.initial_lower, problem.initial_upper)
    arrays = analysis.reach_arrays(
        result, Grid(*problem.edges()), *init, max_steps=problem.max_steps, margin=problem.reach.margin
    )
    write_npz_atomic(path, arrays)
