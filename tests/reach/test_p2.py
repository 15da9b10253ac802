"""P2: hand-computed reachable sets, the paper's forward_reach, simulated trajectories inside every R_t."""

from __future__ import annotations

import numpy as np
import pytest

from verigan._errors import ProblemError
from verigan.reach import p2
from verigan.reach.cells import Grid, Partition
from verigan.reach.dynamics import SUBSTEPS, substep
from verigan.reach.successors import from_table

from . import _reference as ref
from ._tables import grid, linear_table, table
from .test_p1 import _cell_of, _graph


def test_hand_graph_not_accumulated_and_convergence_step():
    # 0 -> 1 -> {2, 3}; 2 -> 3; 3 -> 3: R = {0}, {1}, {2, 3}, {3}, {3}: converged at t = 3
    g = _graph({0: [1], 1: [2, 3], 2: [3], 3: [3]}, 4)
    r = p2.solve(g, np.array([True, False, False, False]), max_steps=50)
    assert [list(np.flatnonzero(s)) for s in r.reach] == [[0], [1], [2, 3], [3], [3]]
    assert r.converged_step == 3
    # a 2-cycle never converges; the sets are not accumulated
    r = p2.solve(_graph({0: [1], 1: [0]}, 2), np.array([True, False]), max_steps=5)
    assert r.converged_step == -1 and r.reach.shape == (6, 2)
    assert [int(np.flatnonzero(s)[0]) for s in r.reach] == [0, 1, 0, 1, 0, 1]
    # an unknown cell may go anywhere
    r = p2.solve(_graph({0: [1], 1: [1]}, 3, unknown=[1]), np.array([True, False, False]), max_steps=3)
    assert r.reach[2].all() and r.reached_unknown.tolist() == [False, True, True, True]
    with pytest.raises(ProblemError, match="max_steps -1"):
        p2.solve(g, np.ones(4, dtype=bool), max_steps=-1)


def test_straight_ahead_spreads_one_theta_cell_per_step():
    # φ ≡ 0 from the cell p ∈ [0, 1], θ ∈ [0, 10]: each step adds the θ-neighbours (closed edges) and the p
    # range grows to [min p + 5 sin θ_min, max p + 5 sin θ_max] over the reached cells
    g = Grid(np.arange(-20.0, 21.0), np.arange(-30.0, 31.0, 10.0))
    t = table(g, 0.0, 0.0)
    init = p2.initial_set(t.partition, [0.2, 1.0], [0.8, 9.0])
    assert np.flatnonzero(init).tolist() == [20 * 6 + 3]
    r = p2.solve(from_table(t), init, max_steps=2)
    rows = [sorted({int(c) % 6 for c in np.flatnonzero(s)}) for s in r.reach]
    assert rows == [[3], [2, 3, 4], [1, 2, 3, 4, 5]]
    # step 1: from p ∈ [0, 1], θ ∈ [0, 10] the box is p ∈ [0, 1 + 5 sin 10°] = [0, 1.868]: p cells -1 .. 1
    assert sorted({int(c) // 6 - 20 for c in np.flatnonzero(r.reach[1])}) == [-1, 0, 1]


def test_initial_set_closed_clamped_or_refused():
    part = Partition.from_grid(Grid(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0])))
    np.testing.assert_array_equal(p2.initial_set(part, [1.0, 0.2], [1.5, 0.4]), [True, True])
    np.testing.assert_array_equal(p2.initial_set(part, [0.5, 0.2], [1.0, 0.4]), [True, True])
    np.testing.assert_array_equal(p2.initial_set(part, [0.5, 0.2], [0.9, 0.4]), [True, False])
    np.testing.assert_array_equal(p2.initial_set(part, [5.0, 0.2], [6.0, 0.4]), [False, True])  # clamped
    with pytest.raises(ProblemError, match="reaches past the grid"):
        p2.initial_set(part, [5.0, 0.2], [6.0, 0.4], grid_exit="fail")
    with pytest.raises(ProblemError, match="exceeds upper"):
        p2.initial_set(part, [1.0, 0.2], [0.5, 0.4])


def test_matches_the_papers_forward_reach(rng):
    g = grid(p=(-12, 12, 32), theta=(-32, 32, 32))
    root, leaves = ref.build([-12.0, -32.0], [12.0, 32.0], [0.75, 2.0])
    leaf_cell = np.array(
        [np.searchsorted(g.p_edges, lf.lower[0]) * 32 + np.searchsorted(g.theta_edges, lf.lower[1]) for lf in leaves]
    )
    inverse = np.argsort(leaf_cell)
    for widen in (0.3, 2.0):
        t = linear_table(g, widen=widen)
        init = p2.initial_set(t.partition, [-10.0, -10.0], [10.0, 10.0])
        r = p2.solve(from_table(t), init, max_steps=50)
        succ = ref.successors(root, leaves, t.phi_min[leaf_cell], t.phi_max[leaf_cell])
        trees = ref.forward_reach(succ, init[leaf_cell], 50)
        assert r.reach.shape[0] == len(trees)
        for s, tree in zip(r.reach, trees, strict=True):
            np.testing.assert_array_equal(s, tree[inverse])
        assert r.converged_step == len(trees) - 2 and 3 < r.converged_step < 49


def test_simulated_trajectories_stay_in_the_reachable_sets(rng):
    g = grid(p=(-11, 11, 32), theta=(-30, 30, 32))
    t = linear_table(g, widen=1.0)
    part = t.partition
    init = p2.initial_set(part, [-10.0, -10.0], [10.0, 10.0])
    r = p2.solve(from_table(t), init, max_steps=30)
    n = 300
    p = rng.uniform(-10, 10, n)
    theta = rng.uniform(-10, 10, n)
    p[:4], theta[:4] = [-10, 10, -10, 10], [-10, -10, 10, 10]
    for step in range(r.reach.shape[0]):
        c = _cell_of(part, p, theta, rng)
        assert r.reach[step, c].all(), step
        phi = rng.uniform(t.phi_min[c, None], t.phi_max[c, None], (n, SUBSTEPS))
        for k in range(SUBSTEPS):
            p, theta = substep(p, theta, phi[:, k])
