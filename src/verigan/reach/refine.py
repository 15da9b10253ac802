"""Adaptive refinement (beyond the paper): split inconclusive cells 2 × 2, verify only the new cells, redo P1.

A round takes the cells P1 left inconclusive on the runway (unknown cells and those with the largest successor
boxes first, at most ``max_cells`` of them), splits each at its midpoint in p and θ (as the paper's kd-tree
``split!`` does), computes control bounds for the four sub-cells with the verifier and intersects them with
the parent's bounds (both are sound over the sub-cell, so the intersection is too; a sub-cell the verifier
could not bound keeps its parent's bounds; one whose bounds still reach |φ| ≥ 90°, where the corner rule
does not apply, is left unknown). The refined partition keeps every other cell; P1 on it
(`verigan.reach.p1.solve` over `verigan.reach.successors.successor_graph`, which handles cells of different
sizes) can only certify more: each sub-cell's successor box lies inside its parent's, so a region safe before
stays safe.

Only this module talks to the verifier: ``control_bounds_fn(network, state_lower, state_upper, *, search,
latent_bound, progress)`` with the signature of `verigan.optimize.control_bounds` (the default; ``search``, a
`verigan.optimize.Search`, is passed whole), returning fields ``phi_min``, ``phi_max``, ``gap_min``,
``gap_max``, ``converged`` of shape (K,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verigan._errors import ProblemError
from verigan._typing import Array, BoolArray, IntArray
from verigan.reach.cells import ControlTable, Partition
from verigan.reach.dynamics import successor_boxes


@dataclass(frozen=True, eq=False)
class RoundResult:
    """One refinement round.

    Attributes:
        table: the refined control table (C' cells).
        split: (S,) indices (in the previous table) of the cells that were split.
        verified: number of new cells the verifier bounded (4·S).
    """

    table: ControlTable
    split: IntArray
    verified: int


def select_cells(table: ControlTable, safe: BoolArray, *, max_cells: int | None = None) -> IntArray:
    """Inconclusive on-runway cells to split, unknown first, then by successor-box area (largest first).

    Arguments:
        table: the current cells and bounds.
        safe: (C,) the P1 verdict on them.
        max_cells: split at most this many (None: all).

    Returns:
        (S,) cell indices.
    """
    part = table.partition
    candidates = np.flatnonzero(~safe & ~part.off_runway())
    if candidates.size == 0:
        return candidates
    nl, nu = successor_boxes(
        part.lower[candidates], part.upper[candidates], table.phi_min[candidates], table.phi_max[candidates]
    )
    area = np.prod(nu - nl, axis=1)
    area = np.where(np.isnan(area), np.inf, area)
    order = np.argsort(-area, kind="stable")
    if max_cells is not None:
        order = order[:max_cells]
    return np.sort(candidates[order])


def split_cells(partition: Partition, which: IntArray) -> tuple[Partition, IntArray, BoolArray]:
    """Split the given cells 2 × 2 at their midpoints; the others are kept, in order, first.

    Returns:
        partition: the new partition (kept cells, then four sub-cells per split cell).
        parent: (C',) index of each new cell's cell in the old partition.
        new: (C',) whether the cell is a new sub-cell (needs verification).
    """
    keep = np.ones(partition.n_cells, dtype=bool)
    keep[which] = False
    kept = np.flatnonzero(keep)
    lo, hi = partition.lower[which], partition.upper[which]
    mid = (lo + hi) / 2
    subs_lo, subs_hi = [], []
    for a in range(2):
        for b in range(2):
            subs_lo.append(np.stack([(lo[:, 0], mid[:, 0])[a], (lo[:, 1], mid[:, 1])[b]], axis=1))
            subs_hi.append(np.stack([(mid[:, 0], hi[:, 0])[a], (mid[:, 1], hi[:, 1])[b]], axis=1))
    # interleave: the four sub-cells of each split cell are consecutive
    sub_lower = np.stack(subs_lo, axis=1).reshape(-1, 2)
    sub_upper = np.stack(subs_hi, axis=1).reshape(-1, 2)
    parent = np.concatenate([kept, np.repeat(which, 4)])
    lower = np.concatenate([partition.lower[kept], sub_lower])
    upper = np.concatenate([partition.upper[kept], sub_upper])
    new = np.concatenate([np.zeros(kept.size, dtype=bool), np.ones(4 * len(which), dtype=bool)])
    return Partition(partition.grid, lower, upper, partition.base[parent]), parent, new


def refine_round(
    table: ControlTable,
    safe: BoolArray,
    network,
    *,
    control_bounds_fn=None,
    search=None,
    latent_bound: float = 0.8,
    max_cells: int | None = None,
    which: IntArray | None = None,
    progress=None,
    **overrides,
) -> RoundResult:
    """One round: select inconclusive cells, split them, bound the sub-cells, return the refined table.

    Arguments:
        table: the current cells and bounds; safe: (C,) their P1 verdict.
        network: the one-output network (z1, z2, p, θ) -> φ (degrees) given to the verifier.
        control_bounds_fn: the verifier (default `verigan.optimize.control_bounds`); ``search`` (a
            `verigan.optimize.Search`, default ``Search()``, with ``overrides`` of single fields), latent_bound
            and progress are passed on to it.
        max_cells: split at most this many cells (largest successor boxes first).
        which: the cells to split, if already chosen (`select_cells`; ``safe`` and ``max_cells`` then unused).
    """
    if which is None:
        which = select_cells(table, safe, max_cells=max_cells)
    which = np.asarray(which, dtype=np.int64)
    if which.size == 0:
        return RoundResult(table, which, 0)
    from verigan.optimize.search import search_of

    search = search_of(search, overrides)
    if control_bounds_fn is None:
        from verigan.optimize import control_bounds as control_bounds_fn
    part, parent, new = split_cells(table.partition, which)
    idx = np.flatnonzero(new)
    res = control_bounds_fn(
        network,
        part.lower[idx],
        part.upper[idx],
        search=search,
        latent_bound=latent_bound,
        progress=progress,
    )
    phi_min, phi_max = table.phi_min[parent].copy(), table.phi_max[parent].copy()
    gap_min, gap_max = table.gap_min[parent].copy(), table.gap_max[parent].copy()
    converged = table.converged[parent].copy()
    sub_min, sub_max = _column(res.phi_min, idx.size), _column(res.phi_max, idx.size)
    phi_min[idx] = _tighter(phi_min[idx], sub_min, np.fmax)
    phi_max[idx] = _tighter(phi_max[idx], sub_max, np.fmin)
    bad = phi_min[idx] > phi_max[idx]
    if bad.any():
        k = idx[np.flatnonzero(bad)[0]]
        raise ProblemError(
            f"the verifier's bounds for the sub-cell p ∈ [{part.lower[k, 0]:g}, {part.upper[k, 0]:g}] m, "
            f"θ ∈ [{part.lower[k, 1]:g}, {part.upper[k, 1]:g}]° are disjoint from its parent's: "
            "one of them is unsound"
        )
    # bounds reaching |φ| ≥ 90° say nothing the corner rule can use: leave such a sub-cell unknown (failing)
    useless = idx[(np.abs(phi_min[idx]) >= 90.0) | (np.abs(phi_max[idx]) >= 90.0)]
    phi_min[useless] = phi_max[useless] = np.nan
    gap_min[idx], gap_max[idx] = _column(res.gap_min, idx.size), _column(res.gap_max, idx.size)
    converged[idx] = np.asarray(res.converged, dtype=bool).reshape(idx.size)
    refined = ControlTable(part, phi_min, phi_max, gap_min, gap_max, converged)
    return RoundResult(refined, which, int(idx.size))


@dataclass(frozen=True, eq=False)
class Refinement:
    """P1 after rounds of `refine_round` (``verigan reach --refine N``).

    Attributes:
        table: the refined cells and bounds; safe, failure: (C',) P1's verdict on them and the failure cells.
        shares: (R + 1,) `safe_area_share` before the rounds and after each; seconds: (R,) each round's bounds;
        verified: (R,) sub-cells bounded per round; cells: (R + 1,) cells before and after each round.
    """

    table: ControlTable
    safe: BoolArray
    failure: BoolArray
    shares: Array
    seconds: Array
    verified: IntArray
    cells: IntArray


def safe_area_share(partition: Partition, safe: BoolArray) -> float:
    """Share of the on-runway area (m·deg) covered by certified-safe cells."""
    area = partition.areas()
    on = ~partition.off_runway()
    total = area[on].sum()
    return float(area[on & safe].sum() / total) if total > 0 else 0.0


def _column(values, n: int) -> Array:
    a = np.asarray(values, dtype=np.float64).reshape(n)
    return a


def _tighter(parent: Array, sub: Array, pick) -> Array:
    """Intersect two sound bounds; where one is NaN (not computed), the other (fmax/fmin skip NaN)."""
    return pick(parent, sub)
