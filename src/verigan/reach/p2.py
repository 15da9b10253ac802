"""Property 2 (converge towards the centreline): forward reachable sets from an initial region.

As in the paper, R_0 is the set of cells touching the initial region (closed boxes, the same overlap rule as
for successors) and R_{t+1} is the union of the successor cells of R_t: *not* accumulated, so R_{t+1} need not
contain R_t and the sets can shrink towards the centreline. The iteration stops at the first t with R_{t+1} =
R_t (a fixed point: every later set equals it) or after ``max_steps`` steps. Like the paper's
``forward_reach``, the returned sequence ends with the repeated set, so it holds R_0 … R_{t+1} with R_{t+1} =
R_t when it converged at step t.

Every simulated trajectory from R_0 with steering within the bounds lies in R_t at step t (for the overlap
rule touches every cell containing a point of the successor box). With ``grid_exit="fail"`` boxes are not
clamped to the grid; a step whose set has a successor box leaving the grid is flagged in ``left_grid`` (the
sets are then incomplete). A cell without control bounds may go anywhere: its successors are all cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from verigan._errors import ProblemError
from verigan._typing import BoolArray
from verigan.reach.cells import Partition
from verigan.reach.successors import GRID_EXITS, SuccessorGraph


@dataclass(frozen=True, eq=False)
class P2Result:
    """Forward reachable sets.

    Attributes:
        reach: (T, C) bool, R_0 … R_{T−1} (T ≤ max_steps + 1).
        converged_step: first t with R_{t+1} = R_t (then T = t + 2), or −1 if none within ``max_steps``.
        left_grid: (T,) some cell of R_t has a successor box reaching past the grid (clamped, or dropped with
            ``grid_exit="fail"``).
        reached_unknown: (T,) R_t holds a cell without control bounds (so R_{t+1} is every cell).
    """

    reach: BoolArray
    converged_step: int
    left_grid: BoolArray
    reached_unknown: BoolArray


def initial_set(partition: Partition, lower: ArrayLike, upper: ArrayLike, *, grid_exit: str = "clamp") -> BoolArray:
    """(C,) cells touching the initial region [lower, upper] ((2,) each: p m, θ deg), closed.

    With "clamp" a region beyond the grid touches the edge cells, as in the paper; with "fail" a region
    reaching past the grid is refused (its states could not be followed).
    """
    if grid_exit not in GRID_EXITS:
        raise ProblemError(f"grid_exit {grid_exit!r}: expected one of {', '.join(GRID_EXITS)}")
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    if not (lower <= upper).all():
        raise ProblemError(f"initial region: lower {lower.tolist()} exceeds upper {upper.tolist()}")
    dom_lo, dom_hi = partition.grid.domain
    if grid_exit == "fail" and ((lower < dom_lo) | (upper > dom_hi)).any():
        raise ProblemError(
            f"initial region p ∈ [{lower[0]:g}, {upper[0]:g}] m, θ ∈ [{lower[1]:g}, {upper[1]:g}]° "
            f"reaches past the grid p ∈ [{dom_lo[0]:g}, {dom_hi[0]:g}] m, "
            f"θ ∈ [{dom_lo[1]:g}, {dom_hi[1]:g}]°",
            hint="shrink the initial region, or use --grid-exit clamp to clamp it as the paper does",
        )
    lo_ok = partition.lower <= upper
    hi_ok = partition.upper >= lower
    if grid_exit == "clamp":
        lo_ok |= partition.lower == dom_lo
        hi_ok |= partition.upper == dom_hi
    return np.asarray((lo_ok & hi_ok).all(axis=1))


def solve(graph: SuccessorGraph, initial: BoolArray, *, max_steps: int = 50) -> P2Result:
    """Iterate R_{t+1} = successors(R_t) from R_0 = ``initial`` ((C,) bool) to a fixed point or max_steps."""
    if max_steps < 0:
        raise ProblemError(f"max_steps {max_steps}: must be ≥ 0")
    adjacency_t = graph.matrix().T.tocsr()
    leaves = graph.exits_p | graph.exits_theta
    sets = [np.asarray(initial, dtype=bool).copy()]
    converged = -1
    for t in range(max_steps):
        current = sets[-1]
        if (current & graph.unknown).any():
            nxt = np.ones(graph.n_cells, dtype=bool)
        else:
            nxt = (adjacency_t @ current.astype(np.int64)) > 0
        sets.append(nxt)
        if np.array_equal(nxt, current):
            converged = t
            break
    reach = np.stack(sets)
    left_grid = np.asarray((reach & leaves).any(axis=1))
    reached_unknown = np.asarray((reach & graph.unknown).any(axis=1))
    return P2Result(reach, converged, left_grid, reached_unknown)
