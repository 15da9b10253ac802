"""P1 and P2 from per-cell control bounds, the one route both `verigan reach` and `verigan run` take, and the
layout of its results file (``reach.npz``).

The taxi's successor graph is the paper's (`verigan.reach.successors.from_table`) on the cells where the corner
rule is sound; a cell whose bounds reach |φ| ≥ 90°, or whose corner headings turn past |θ| = 90° within a
step, is made unknown (`usable`): failing in P1, reaching everywhere in P2, which is sound, instead of
stopping the analysis. The failure cells are those not inside the problem's safe box
(`verigan.reach.cells.Partition.failure`; the taxi's: |p| ≤ 10 m, the runway).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from verigan._typing import BoolArray
from verigan.reach import p1, p2, refine
from verigan.reach.cells import ControlTable, Grid, Partition
from verigan.reach.dynamics import corner_rule_applies
from verigan.reach.successors import SuccessorGraph, from_table

if TYPE_CHECKING:
    from verigan.reach.multistep import Outcome


@dataclass(frozen=True, eq=False)
class ReachResult:
    """P1 and P2 on one successor graph.

    Attributes:
        graph: the successor graph; p1, p2: the verdicts.
        failure: (C,) the failure cells (not inside the safe box); unusable: (C,) cells made unknown (`usable`).
    """

    graph: SuccessorGraph
    p1: p1.P1Result
    p2: p2.P2Result
    failure: BoolArray
    unusable: BoolArray


@dataclass(frozen=True, eq=False)
class RefinedReach(ReachResult):
    """P1 and P2 on the edges `verigan.reach.multistep.refine_edges` refined (``graph``, ``p1``, ``p2``; P2 entry t
    at control step ``steps_per_edge · t``), with the paper's verdicts on the same table beside them.

    Attributes:
        paper: the paper's `ReachResult`; outcome: the `verigan.reach.multistep.Outcome` (edges, rounds, boxes,
            history, why it stopped); method: "subcell" or "unrolled"; steps_per_edge: control steps per edge.
        boxes_computed: steering bounds computed during the refinement (the rest were found stored);
        seconds: how long it took.
    """

    paper: ReachResult
    outcome: Outcome
    method: str
    steps_per_edge: int
    boxes_computed: int
    seconds: float


def usable(table: ControlTable) -> tuple[ControlTable, BoolArray]:
    """The table with the cells the corner rule cannot use made unknown, and which those were."""
    part = table.partition
    bad = ~table.unknown() & ~corner_rule_applies(part.lower, part.upper, table.phi_min, table.phi_max)
    return unknown_where(table, bad), bad


def unknown_where(table: ControlTable, bad: BoolArray) -> ControlTable:
    """The table with the ``bad`` cells' bounds made unknown (NaN)."""
    if not bad.any():
        return table
    nan = np.where(bad, np.nan, 1.0)
    return ControlTable(
        table.partition, table.phi_min * nan, table.phi_max * nan, table.gap_min, table.gap_max, table.converged
    )


def taxi_graph(table: ControlTable, *, grid_exit: str = "clamp", margin: float = 0.0):
    """The paper's successor graph of the usable cells (`usable`) and which cells were not."""
    table, unusable = usable(table)
    return from_table(table, grid_exit=grid_exit, margin=margin), unusable


def solve(
    graph: SuccessorGraph,
    partition: Partition,
    failure: BoolArray,
    initial_lower,
    initial_upper,
    *,
    max_steps: int,
    unusable: BoolArray | None = None,
) -> ReachResult:
    """P1 (which cells never reach a failure cell) and P2 (the reachable sets from the initial box)."""
    r1 = p1.solve(graph, failure)
    init = p2.initial_set(partition, initial_lower, initial_upper, grid_exit=graph.grid_exit)
    r2 = p2.solve(graph, init, max_steps=max_steps)
    none = np.zeros(partition.n_cells, dtype=bool)
    return ReachResult(graph, r1, r2, failure, none if unusable is None else unusable)


def refine_p1(
    table: ControlTable, safe: BoolArray, network, *, rounds: int, safe_lower, safe_upper, search, latent_bound: float,
    grid_exit: str = "clamp", margin: float = 0.0, max_cells: int | None = None, progress=None, on_round=None,
) -> refine.Refinement:  # fmt: skip
    """Up to ``rounds`` of `verigan.reach.refine.refine_round`, P1 on the refined partition after each (failure:
    not inside the safe box ``[safe_lower, safe_upper]``); stops early when nothing is left to refine.

    ``progress(done, total)`` follows each round's sub-cell bounds; ``on_round(k, result, refinement)`` is called
    after round ``k`` with its `RoundResult` and the `Refinement` so far.
    """
    shares = [refine.safe_area_share(table.partition, safe)]
    seconds: list[float] = []
    verified: list[int] = []
    cells = [table.partition.n_cells]
    failure = table.partition.failure(safe_lower, safe_upper)

    def so_far() -> refine.Refinement:
        return refine.Refinement(table, safe, failure, np.array(shares), np.array(seconds),
                                 np.array(verified, dtype=np.int64), np.array(cells, dtype=np.int64))  # fmt: skip

    for k in range(1, rounds + 1):
        which = refine.select_cells(table, safe, max_cells=max_cells)
        total, done = 4 * which.size, [0]

        def bounded(sub, _bounds, total=total, done=done):
            done[0] += len(sub)
            if progress is not None:
                progress(done[0], total)

        start = time.perf_counter()
        step = refine.refine_round(table, safe, network, which=which, search=search, latent_bound=latent_bound,
                                   progress=bounded)  # fmt: skip
        elapsed = time.perf_counter() - start
        if step.verified == 0:
            break
        table = step.table
        graph, _ = taxi_graph(table, grid_exit=grid_exit, margin=margin)
        failure = table.partition.failure(safe_lower, safe_upper)
        safe = p1.solve(graph, failure).safe
        shares.append(refine.safe_area_share(table.partition, safe))
        seconds.append(elapsed)
        verified.append(step.verified)
        cells.append(table.partition.n_cells)
        if on_round is not None:
            on_round(k, step, so_far())
    return so_far()


def reach_arrays(result: ReachResult, grid: Grid, initial_lower, initial_upper, *, max_steps: int, margin: float):
    """The arrays of a ``reach.npz``: maps (n_p, n_θ), P2 sets (steps + 1, n_p, n_θ), the grid and the analysis'
    settings; for a `RefinedReach`, its verdicts with the paper's beside them (``paper_*``) and the refinement's
    figures (``refine_*``, ``level``, ``may_fail``). The one writer of that layout (``verigan reach`` and
    ``verigan run``)."""
    if isinstance(result, RefinedReach):
        paper = reach_arrays(result.paper, grid, initial_lower, initial_upper, max_steps=max_steps, margin=margin)
        return {**paper, **_refined_arrays(result, paper, grid.shape)}
    r1, r2 = result.p1, result.p2
    return dict(
        safe=r1.safe.reshape(grid.shape),
        failing=r1.failing.reshape(grid.shape),
        off_runway=r1.off_runway.reshape(grid.shape),
        reach=r2.reach.reshape((-1,) + grid.shape),
        converged_step=np.int64(r2.converged_step),
        left_grid=r2.left_grid,
        reached_unknown=r2.reached_unknown,
        p_edges=grid.p_edges,
        theta_edges=grid.theta_edges,
        init_p=np.array([initial_lower[0], initial_upper[0]], dtype=np.float64),
        init_theta=np.array([initial_lower[1], initial_upper[1]], dtype=np.float64),
        max_steps=np.int64(max_steps),
        grid_exit=np.str_(result.graph.grid_exit),
        margin=np.float64(margin),
        method=np.str_("paper"),
        steps_per_edge=np.int64(1),
        times=np.arange(r2.reach.shape[0], dtype=np.int64),
    )


def refinement_arrays(refinement: refine.Refinement, *, network: str, latent_bound: float, search) -> dict:
    """The ``refined_*`` and ``refine_*`` arrays of a ``reach.npz`` after ``--refine`` rounds (their writer):
    the refined partition with its bounds and P1 verdict, and each round's figures."""
    part, t = refinement.table.partition, refinement.table
    return dict(
        refined_lower=part.lower,
        refined_upper=part.upper,
        refined_base=part.base,
        refined_phi_min=t.phi_min,
        refined_phi_max=t.phi_max,
        refined_safe=refinement.safe,
        refined_off_runway=refinement.failure,
        refine_safe_share=refinement.shares,
        refine_seconds=refinement.seconds,
        refine_verified=refinement.verified,
        refine_cells=refinement.cells,
        refine_network=np.str_(network),
        refine_settings=np.array([latent_bound, search.tol, search.max_splits]),
    )


def _refined_arrays(result: RefinedReach, paper: dict, shape) -> dict:
    r1, r2, out = result.p1, result.p2, result.outcome
    times = result.steps_per_edge * np.arange(r2.reach.shape[0], dtype=np.int64)
    return dict(
        paper_safe=paper["safe"],
        paper_reach=paper["reach"],
        paper_converged_step=paper["converged_step"],
        safe=r1.safe.reshape(shape),
        failing=r1.failing.reshape(shape),
        reach=r2.reach.reshape((-1, *shape)),
        times=times,
        converged_step=np.int64(times[r2.converged_step] if r2.converged_step >= 0 else -1),
        converged_edge=np.int64(r2.converged_step),
        left_grid=r2.left_grid,
        reached_unknown=r2.reached_unknown,
        method=np.str_(result.method),
        steps_per_edge=np.int64(result.steps_per_edge),
        level=out.level.reshape(shape),
        may_fail=out.may_fail.reshape(shape),
        graph_level=np.int64(out.graph_level),
        pieces=np.array(out.pieces, dtype=np.int64),
        sets_level=np.int64(-1 if out.sets_level is None else out.sets_level),
        refine_history=np.array(out.history, dtype=np.int64).reshape(-1, 3),
        refine_rounds=np.int64(out.rounds),
        refine_boxes=np.int64(out.boxes),
        refine_stopped=np.str_(out.stopped),
        refine_seconds=np.float64(result.seconds),
    )
