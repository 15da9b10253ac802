"""The successor graph: which cells a cell's successor box touches.

A cell c' is a successor of c when c' touches c's successor box, boundaries closed (an edge exactly on a box
end touches both neighbouring cells), as the paper's kd-tree search (``get_overlapping_nodes``) decides it.
Off the grid the paper clamps: a box reaching past the grid's outer edge touches the edge cells, so a cell's
outer edges count as extending to infinity (`GRID_EXITS` "clamp"). The conservative alternative "fail" uses
plain closed overlap and counts a box leaving the grid in θ as a failure (P1) or an escape (P2). A box leaving
the grid in p is a failure in P1 in either mode: under clamping it touches the edge cells, which are off the
runway whenever the grid extends past |p| = 10 (as the paper's p ∈ [−11, 11] does), so that is the paper's
answer there, and the sound one elsewhere.

Candidates are found on the base grid (`Grid.index_ranges`) and tested exactly against the partition's cells,
so refined partitions with cells of different sizes are handled by the same code; on an unrefined partition
the test reduces to the grid ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from verigan._errors import InputError
from verigan._typing import Array, BoolArray, IntArray
from verigan.reach.cells import ControlTable, Partition
from verigan.reach.dynamics import successor_boxes

GRID_EXITS = ("clamp", "fail")


@dataclass(frozen=True, eq=False)
class SuccessorGraph:
    """Successor cells of every cell of a partition, in CSR form.

    Attributes:
        indptr: (C + 1,) int, successors of cell c are ``indices[indptr[c]:indptr[c+1]]`` (sorted).
        indices: (E,) int.
        unknown: (C,) cells without a successor box (no control bounds): it may reach anywhere.
        exits_p, exits_theta: (C,) successor box reaches past the grid's outer edges in p / in θ.
        grid_exit: "clamp" or "fail" (module docstring).
    """

    indptr: IntArray
    indices: IntArray
    unknown: BoolArray
    exits_p: BoolArray
    exits_theta: BoolArray
    grid_exit: str

    @property
    def n_cells(self) -> int:
        return self.indptr.size - 1

    @property
    def n_edges(self) -> int:
        return self.indices.size

    def matrix(self) -> sp.csr_array:
        """(C, C) boolean adjacency, row = cell, column = successor."""
        data = np.ones(self.indices.size, dtype=bool)
        return sp.csr_array((data, self.indices, self.indptr), shape=(self.n_cells, self.n_cells))

    def successors(self, c: int) -> IntArray:
        return self.indices[self.indptr[c] : self.indptr[c + 1]]


def successor_graph(
    partition: Partition, next_lower: Array, next_upper: Array, *, grid_exit: str = "clamp"
) -> SuccessorGraph:
    """Successor cells of every cell, from its successor box.

    Arguments:
        partition: the C cells (and their base grid).
        next_lower, next_upper: (C, 2) successor boxes (`dynamics.successor_boxes`), NaN rows for unknown
            cells.
        grid_exit: "clamp" (the paper) or "fail" (module docstring).

    Returns:
        The graph; unknown cells have no listed successors (their ``unknown`` flag says "anywhere").
    """
    if grid_exit not in GRID_EXITS:
        raise InputError(f"grid_exit {grid_exit!r}: expected one of {', '.join(GRID_EXITS)}")
    grid = partition.grid
    n_theta_base = grid.shape[1]
    unknown = np.asarray(~(np.isfinite(next_lower).all(axis=1) & np.isfinite(next_upper).all(axis=1)))
    dom_lo, dom_hi = grid.domain
    exits = np.zeros(next_lower.shape, dtype=bool)
    known = np.flatnonzero(~unknown)
    lo_k, hi_k = next_lower[known], next_upper[known]
    exits[known] = (lo_k < dom_lo) | (hi_k > dom_hi)

    # base-grid cells touched (clamped ranges): candidates for the exact test
    r_lo, r_hi = grid.index_ranges(lo_k, hi_k)
    n_p = np.maximum(r_hi[:, 0] - r_lo[:, 0] + 1, 0)  # an inverted box (lower > upper) touches nothing
    n_t = np.maximum(r_hi[:, 1] - r_lo[:, 1] + 1, 0)
    counts = n_p * n_t
    src = np.repeat(known, counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    n_t_rep = np.repeat(n_t, counts)
    base_ip = np.repeat(r_lo[:, 0], counts) + offset // n_t_rep
    base_it = np.repeat(r_lo[:, 1], counts) + offset % n_t_rep
    base = base_ip * n_theta_base + base_it

    # partition cells inside each base cell
    order = np.argsort(partition.base, kind="stable")
    members_ptr = np.zeros(grid.n_cells + 1, dtype=np.int64)
    np.cumsum(np.bincount(partition.base, minlength=grid.n_cells), out=members_ptr[1:])
    m_counts = members_ptr[base + 1] - members_ptr[base]
    m_offset = np.arange(m_counts.sum()) - np.repeat(np.cumsum(m_counts) - m_counts, m_counts)
    dst = order[np.repeat(members_ptr[base], m_counts) + m_offset]
    src = np.repeat(src, m_counts)

    # exact closed-overlap test (outer grid edges extend to infinity when clamping)
    box_lo, box_hi = next_lower[src], next_upper[src]
    cell_lo, cell_hi = partition.lower[dst], partition.upper[dst]
    lo_ok = cell_lo <= box_hi
    hi_ok = cell_hi >= box_lo
    if grid_exit == "clamp":
        lo_ok |= cell_lo == dom_lo
        hi_ok |= cell_hi == dom_hi
    keep = (lo_ok & hi_ok).all(axis=1)
    src, dst = src[keep], dst[keep]

    # CSR by source; sort successors within each row
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    indptr = np.zeros(partition.n_cells + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=partition.n_cells), out=indptr[1:])
    return SuccessorGraph(indptr, dst.astype(np.int64), unknown, exits[:, 0], exits[:, 1], grid_exit)


def from_table(table: ControlTable, *, grid_exit: str = "clamp", margin: float = 0.0) -> SuccessorGraph:
    """The successor graph of a control table: successor boxes (`dynamics.successor_boxes`), then overlaps."""
    partition = table.partition
    next_lower, next_upper = successor_boxes(
        partition.lower, partition.upper, table.phi_min, table.phi_max, margin=margin
    )
    return successor_graph(partition, next_lower, next_upper, grid_exit=grid_exit)
