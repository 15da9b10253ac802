"""Property 1 (never leave the runway): the cells from which no failure is reachable.

The paper assigns F = 1 to failure cells (p_min < −10 or p_max > 10) and F(c) = max over successors c' of
F(c') elsewhere, iterated to a fixed point from F = 0. That least fixed point is reverse reachability: F(c) =
1 exactly when some path in the successor graph leads from c to a failure cell. It is computed here as one
breadth-first search over the reversed edges from all failing cells at once (linear in the number of edges),
not by value iteration sweeps. Beyond the paper, cells without control bounds, and cells whose successor box
leaves the grid in p (or in θ with ``grid_exit="fail"``), also fail: conservative, and identical to the paper
wherever its rules apply (see `verigan.reach.successors`).

A safe cell (F = 0) is certified: every trajectory from it, under any steering within the bounds of the cells
it visits, stays on the runway forever. F = 1 means inconclusive, not unsafe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from verigan._typing import BoolArray
from verigan.reach.successors import SuccessorGraph


@dataclass(frozen=True, eq=False)
class P1Result:
    """The P1 verdict per cell.

    Attributes:
        safe: (C,) certified safe (F = 0).
        failing: (C,) failure sources: off the runway, unknown bounds, or a successor box leaving the grid
            (in p; in θ too with ``grid_exit="fail"``).
        off_runway: (C,) the paper's failure cells (p_min < −10 or p_max > 10).
    """

    safe: BoolArray
    failing: BoolArray
    off_runway: BoolArray


def failure_sources(graph: SuccessorGraph, off_runway: BoolArray) -> BoolArray:
    """(C,) cells that fail by themselves (no path needed): see `P1Result.failing`."""
    failing = off_runway | graph.unknown | graph.exits_p
    if graph.grid_exit == "fail":
        failing = failing | graph.exits_theta
    return failing


def solve(graph: SuccessorGraph, off_runway: BoolArray) -> P1Result:
    """P1 on a successor graph: cells from which no failure source is reachable.

    Arguments:
        graph: the successor graph over C cells.
        off_runway: (C,) the failure cells (`Partition.off_runway`).

    Returns:
        The verdict; ``safe`` is the complement of backward reachability from the failure sources.
    """
    n = graph.n_cells
    failing = failure_sources(graph, off_runway)
    # reversed edges (successor -> cell) plus a virtual node n pointing at every failure source
    src = np.repeat(np.arange(n, dtype=np.int64), np.diff(graph.indptr))
    sources = np.flatnonzero(failing)
    rows = np.concatenate([graph.indices, np.full(sources.size, n, dtype=np.int64)])
    cols = np.concatenate([src, sources])
    reverse = sp.csr_array((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n + 1, n + 1))
    reached = csgraph.breadth_first_order(reverse, n, directed=True, return_predecessors=False)
    may_fail = np.zeros(n + 1, dtype=bool)
    may_fail[reached] = True
    return P1Result(~may_fail[:n], failing, off_runway.copy())
