"""P1: hand-made graphs and tables with known answers, the paper's value iteration, closed-loop simulation."""

from __future__ import annotations

import numpy as np

from verigan.reach import p1
from verigan.reach.cells import Partition
from verigan.reach.dynamics import SUBSTEPS, substep
from verigan.reach.successors import SuccessorGraph, from_table

from . import _reference as ref
from ._tables import grid, linear_table, table


def _graph(successors, n, **flags):
    indptr = np.cumsum([0] + [len(successors.get(c, [])) for c in range(n)])
    indices = np.concatenate([np.array(sorted(successors.get(c, [])), dtype=np.int64) for c in range(n)])
    f = {k: np.zeros(n, dtype=bool) for k in ("unknown", "exits_p", "exits_theta")}
    for k, cells in flags.items():
        if k != "grid_exit":
            f[k][list(cells)] = True
    return SuccessorGraph(
        indptr, indices, f["unknown"], f["exits_p"], f["exits_theta"], flags.get("grid_exit", "clamp")
    )


def test_hand_graph():
    # 0 -> 1 -> 2 (off runway); 3 <-> 4 closed loop; 5 -> 3 and 5 -> 0; 6 -> 6 but unknown; 7 -> 6;
    # 8 exits in θ (harmless when clamping), 9 exits in p
    succ = {0: [1], 1: [2], 2: [2], 3: [4], 4: [3, 4], 5: [0, 3], 6: [6], 7: [6], 8: [8], 9: [9]}
    off = np.zeros(10, dtype=bool)
    off[2] = True
    r = p1.solve(_graph(succ, 10, unknown=[6], exits_theta=[8], exits_p=[9]), off)
    np.testing.assert_array_equal(np.flatnonzero(r.safe), [3, 4, 8])
    np.testing.assert_array_equal(np.flatnonzero(r.failing), [2, 6, 9])
    r = p1.solve(_graph(succ, 10, unknown=[6], exits_theta=[8], exits_p=[9], grid_exit="fail"), off)
    np.testing.assert_array_equal(np.flatnonzero(r.safe), [3, 4])


def test_straight_ahead_is_never_safe():
    # φ ≡ 0: headings spread over closed θ edges to every column, and a column with θ ≥ 1.875° > 0 drifts in p
    # by at least 5 sin 1.875° per step until it leaves the runway: no cell is safe.
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 32))
    t = table(g, 0.0, 0.0)
    graph = from_table(t)
    r = p1.solve(graph, t.partition.off_runway())
    assert not r.safe.any()
    assert r.off_runway.sum() == 2 * 32 and (r.failing >= r.off_runway).all()  # p edges at ±9.625 and ±11


def test_unknown_cell_fails_and_poisons_its_predecessors():
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    t = linear_table(g, widen=0.5)
    safe = p1.solve(from_table(t), t.partition.off_runway()).safe
    assert safe.mean() > 0.5
    k = int(np.flatnonzero(safe)[len(np.flatnonzero(safe)) // 2])
    t.phi_min[k] = np.nan
    safe2 = p1.solve(from_table(t), t.partition.off_runway()).safe
    assert not safe2[k] and (safe2 <= safe).all()


def test_fail_mode_is_stricter_than_clamp():
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    t = linear_table(g, widen=0.5)
    clamp = p1.solve(from_table(t, grid_exit="clamp"), t.partition.off_runway()).safe
    c = int(np.flatnonzero(clamp & (t.partition.upper[:, 1] == 30.0))[0])  # a safe cell in the top θ row
    t.phi_max[c] = 8.0  # may turn further up: its box now leaves the grid above θ = 30°
    clamp = p1.solve(from_table(t, grid_exit="clamp"), t.partition.off_runway()).safe
    fail = p1.solve(from_table(t, grid_exit="fail"), t.partition.off_runway()).safe
    assert clamp[c] and not fail[c] and (fail <= clamp).all()


def test_matches_the_papers_value_iteration(rng):
    g = grid(p=(-12, 12, 32), theta=(-32, 32, 32))
    root, leaves = ref.build([-12.0, -32.0], [12.0, 32.0], [0.75, 2.0])
    leaf_cell = np.array(
        [np.searchsorted(g.p_edges, lf.lower[0]) * 32 + np.searchsorted(g.theta_edges, lf.lower[1]) for lf in leaves]
    )
    for widen in (0.2, 1.0, 2.0):
        t = linear_table(g, widen=widen)
        t.phi_min[:] -= rng.uniform(0, widen / 2, g.n_cells)
        safe = p1.solve(from_table(t), t.partition.off_runway()).safe
        succ = ref.successors(root, leaves, t.phi_min[leaf_cell], t.phi_max[leaf_cell])
        expected = ref.model_check(leaves, succ)
        np.testing.assert_array_equal(safe[leaf_cell], expected)
        assert 0 < safe.sum() < g.n_cells


def _cell_of(part, p, theta, rng):
    """Index of a cell containing each state; a state on a shared edge picks one of its cells at random."""
    inside = (
        (part.lower[None, :, 0] <= p[:, None])
        & (p[:, None] <= part.upper[None, :, 0])
        & (part.lower[None, :, 1] <= theta[:, None])
        & (theta[:, None] <= part.upper[None, :, 1])
    )
    assert inside.any(axis=1).all()
    scores = np.where(inside, rng.random(inside.shape), -1.0)
    return np.argmax(scores, axis=1)


def test_simulated_trajectories_from_safe_cells_stay_on_the_runway(rng):
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    t = linear_table(g, widen=1.0)
    part: Partition = t.partition
    safe = p1.solve(from_table(t), part.off_runway()).safe
    start = np.flatnonzero(safe)
    c = rng.choice(start, 400)
    p = rng.uniform(part.lower[c, 0], part.upper[c, 0])
    theta = rng.uniform(part.lower[c, 1], part.upper[c, 1])
    for _ in range(40):
        c = _cell_of(part, p, theta, rng)
        assert safe[c].all()  # the safe set is closed under the successor rule
        phi = rng.uniform(t.phi_min[c, None], t.phi_max[c, None], (c.size, SUBSTEPS))
        for k in range(SUBSTEPS):
            p, theta = substep(p, theta, phi[:, k])
            assert (np.abs(p) <= 10.0).all()
