"""Successor graph: closed overlaps, clamp vs fail, refined partitions, and the paper's kd-tree search."""

from __future__ import annotations

import numpy as np
import pytest

from verigan._errors import InputError
from verigan.reach.cells import Grid, Partition
from verigan.reach.successors import from_table, successor_graph

from . import _reference as ref
from ._tables import grid, table


def _cells(g, flat):
    return sorted(tuple(int(v) for v in divmod(int(c), g.shape[1])) for c in flat)


def test_hand_computed_successors_straight_ahead():
    # 1 m × 30° cells; φ ≡ 0: cell p ∈ [0, 1], θ ∈ [0, 30] moves to p ∈ [0, 1 + 5 sin 30°] = [0, 3.5]
    g = Grid(np.arange(-5.0, 6.0), np.array([-60.0, -30.0, 0.0, 30.0, 60.0]))
    graph = from_table(table(g, 0.0, 0.0))
    c = 5 * 4 + 2  # i_p = 5 (p ∈ [0, 1]), i_θ = 2 (θ ∈ [0, 30])
    # closed: p = 0 touches the cell [-1, 0]; θ = 0 and θ = 30 touch the θ-neighbours
    assert _cells(g, graph.successors(c)) == [(i, j) for i in range(4, 9) for j in (1, 2, 3)]
    # θ ∈ [-30, 0]: p ∈ [0 - 2.5, 1 + 0] -> p cells [-3, -2] ... [1, 2]
    assert _cells(g, graph.successors(5 * 4 + 1)) == [(i, j) for i in range(2, 7) for j in (0, 1, 2)]


def test_clamp_and_fail_modes():
    g = Grid(np.arange(-2.0, 3.0), np.array([-10.0, 0.0, 10.0]))
    phi = np.zeros(g.shape)
    phi[2, 1] = 12.0  # θ ∈ [0, 10] turns by ~21°: the box leaves the grid above θ = 10
    t = table(g, phi, phi)
    clamp, fail = from_table(t, grid_exit="clamp"), from_table(t, grid_exit="fail")
    c = 2 * 2 + 1
    assert clamp.exits_theta[c] and fail.exits_theta[c] and clamp.exits_theta.sum() == 1
    # the box θ ∈ [0 + 21.3, 10 + 21.3] lies wholly above the grid: clamped to the top row, or nothing
    assert {j for _, j in _cells(g, clamp.successors(c))} == {1}
    assert fail.successors(c).size == 0
    assert np.array_equal(
        clamp.indices[clamp.indptr[0] : clamp.indptr[c]], fail.indices[fail.indptr[0] : fail.indptr[c]]
    )
    # a box leaving in p is flagged in both modes; clamping keeps the edge cells
    assert clamp.exits_p[3 * 2 + 1] and _cells(g, clamp.successors(3 * 2 + 1))[-1] == (3, 1)
    with pytest.raises(InputError, match="grid_exit 'wrap'"):
        from_table(t, grid_exit="wrap")


def test_unknown_cells_have_no_listed_successors():
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 4))
    phi = np.zeros(g.shape)
    phi[1, 1] = np.nan
    graph = from_table(table(g, phi, phi))
    assert graph.unknown[1 * 4 + 1] and graph.unknown.sum() == 1 and graph.successors(5).size == 0


def _brute_force(part, nl, nu, clamp):
    dom_lo, dom_hi = part.grid.domain
    out = []
    for c in range(part.n_cells):
        lo_ok = part.lower <= nu[c]
        hi_ok = part.upper >= nl[c]
        if clamp:
            lo_ok |= part.lower == dom_lo
            hi_ok |= part.upper == dom_hi
        out.append(np.flatnonzero((lo_ok & hi_ok).all(axis=1)))
    return out


def _refined(g, rng, fraction=0.3):
    """Split a random subset of grid cells 2 × 2 (midpoints), and one of the new cells again."""
    base = Partition.from_grid(g)
    lower, upper, owner = [], [], []
    for c in range(base.n_cells):
        lo, hi = base.lower[c], base.upper[c]
        if rng.random() < fraction:
            mid = (lo + hi) / 2
            for a in range(2):
                for b in range(2):
                    sl = np.array([(lo[0], mid[0])[a], (lo[1], mid[1])[b]])
                    su = np.array([(mid[0], hi[0])[a], (mid[1], hi[1])[b]])
                    lower.append(sl), upper.append(su), owner.append(c)
        else:
            lower.append(lo), upper.append(hi), owner.append(c)
    return Partition(g, np.array(lower), np.array(upper), np.array(owner))


@pytest.mark.parametrize("grid_exit", ["clamp", "fail"])
def test_refined_partition_matches_brute_force(rng, grid_exit):
    g = grid(p=(-11, 11, 8), theta=(-30, 30, 8))
    part = _refined(g, rng)
    n = part.n_cells
    centre = rng.uniform(part.grid.domain[0] - 3, part.grid.domain[1] + 3, (n, 2))
    half = rng.uniform(0, 4, (n, 2))
    nl, nu = centre - half, centre + half
    # some boxes end exactly on edges of the partition
    nl[:10] = part.lower[rng.integers(0, n, 10)]
    nu[5:15] = part.upper[rng.integers(0, n, 10)]
    nu = np.maximum(nu, nl)
    graph = successor_graph(part, nl, nu, grid_exit=grid_exit)
    expected = _brute_force(part, nl, nu, grid_exit == "clamp")
    for c in range(n):
        np.testing.assert_array_equal(graph.successors(c), expected[c])


def test_matches_the_papers_kd_tree_search(rng):
    # dyadic grid: the kd-tree's midpoint splits are exactly the linspace edges
    g = grid(p=(-12, 12, 16), theta=(-32, 32, 16))
    root, leaves = ref.build([-12.0, -32.0], [12.0, 32.0], [1.5, 4.0])
    assert len(leaves) == g.n_cells
    leaf_cell = [
        int(np.searchsorted(g.p_edges, lf.lower[0])) * 16 + int(np.searchsorted(g.theta_edges, lf.lower[1]))
        for lf in leaves
    ]
    part = Partition.from_grid(g)
    for lf, c in zip(leaves, leaf_cell, strict=True):
        assert (lf.lower == part.lower[c]).all() and (lf.upper == part.upper[c]).all()
    mid = (part.lower + part.upper) / 2
    lo = -0.74 * mid[:, 0] - 0.44 * mid[:, 1] + rng.uniform(-8, 0, part.n_cells)
    hi = lo + rng.uniform(0, 8, part.n_cells)
    lo[::7] = hi[::7] = np.round(lo[::7])  # exact values: boxes on edges
    graph = from_table(table(g, lo.reshape(g.shape), hi.reshape(g.shape)))
    succ = ref.successors(root, leaves, lo[leaf_cell], hi[leaf_cell])
    for lf, c in zip(leaves, leaf_cell, strict=True):
        assert list(graph.successors(c)) == sorted(leaf_cell[j] for j in succ[lf.index])
