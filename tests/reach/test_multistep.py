"""Sub-cell and unrolled edges: the corner rule on any box, sub-cells, the composed paper graph, closed-loop
simulations inside every reported set, and the successor sets against an exact (MILP) oracle."""

from __future__ import annotations

import numpy as np
import pytest

from tests._milp import SOLVER_TOL, milp_maximum
from verigan._errors import ProblemError
from verigan.optimize import control_bounds
from verigan.reach import multistep, p1, p2
from verigan.reach.cells import ControlTable, Grid, Partition
from verigan.reach.dynamics import control_step, successor_boxes
from verigan.reach.successors import from_table

from ._closedloop import simulate, steering_network
from ._tables import grid, linear_table

LATENT = 0.8


def _engine(net):
    def bounds_fn(lo, hi):
        r = control_bounds(net, lo, hi, latent_bound=LATENT, tol=1e-4, max_splits=200)
        return r.phi_min, r.phi_max

    return bounds_fn


def _oracle(net, widen=0.0):
    """Steering bounds over each state box × the latent box from the MILP: the attained extremes (within
    SOLVER_TOL of the exact ones), widened by ``widen`` (SOLVER_TOL makes them sound)."""

    def bounds_fn(lo, hi):
        out_lo, out_hi = np.empty(lo.shape[0]), np.empty(lo.shape[0])
        for k in range(lo.shape[0]):
            box_lo = np.concatenate([[-LATENT, -LATENT], lo[k]])
            box_hi = np.concatenate([[LATENT, LATENT], hi[k]])
            out_hi[k] = milp_maximum(net, box_lo, box_hi, np.array([1.0])) + widen
            out_lo[k] = -milp_maximum(net, box_lo, box_hi, np.array([-1.0])) - widen
        return out_lo, out_hi

    return bounds_fn


def _table(net, g: Grid) -> ControlTable:
    part = Partition.from_grid(g)
    lo, hi = _engine(net)(part.lower, part.upper)
    n = part.n_cells
    return ControlTable(part, lo, hi, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool))


def _cells_of(g: Grid, p, theta):
    """Flat indices of the cell holding each state (clamped to the grid, as the overlap rule does)."""
    ip = np.clip(np.searchsorted(g.p_edges, p, side="right") - 1, 0, g.shape[0] - 1)
    it = np.clip(np.searchsorted(g.theta_edges, theta, side="right") - 1, 0, g.shape[1] - 1)
    return ip * g.shape[1] + it


def test_step_boxes_is_the_corner_rule_bit_for_bit_and_flags_what_it_cannot_bound():
    g = grid()
    t = linear_table(g, widen=2.0)
    part = t.partition
    lo, hi, ok = multistep.step_boxes(part.lower, part.upper, t.phi_min, t.phi_max)
    ref_lo, ref_hi = successor_boxes(part.lower, part.upper, t.phi_min, t.phi_max)
    assert ok.all() and np.array_equal(lo, ref_lo) and np.array_equal(hi, ref_hi)
    phi_lo, phi_hi = t.phi_min.copy(), t.phi_max.copy()
    phi_lo[0], phi_hi[1], phi_lo[2] = np.nan, 95.0, -89.9  # unknown; |φ| ≥ 90; turns past 90° within a step
    lower, upper = part.lower.copy(), part.upper.copy()
    lower[2, 1] = -85.0
    lo, hi, ok = multistep.step_boxes(lower, upper, phi_lo, phi_hi)
    assert ok.tolist()[:3] == [False, False, False] and ok[3:].all()
    assert np.isnan(lo[:3]).all() and np.isfinite(lo[3:]).all()


def test_subcells_tile_the_cell_exactly_and_nest_in_their_parents():
    lower, upper = np.array([[-11.0, -30.0], [0.1, 0.3]]), np.array([[-10.828125, -29.53125], [0.7, 1.1]])
    for level in (1, 2, 3):
        lo, hi = multistep.subcells(lower, upper, level)
        k = 1 << level
        assert lo.shape == (2, k * k, 2)
        assert np.allclose(np.prod(hi - lo, axis=2).sum(axis=1), np.prod(upper - lower, axis=1))
        assert (lo.min(axis=1) == lower).all() and (hi.max(axis=1) == upper).all()
        up_lo, up_hi = multistep.subcells(lower, upper, level - 1)
        parent = multistep.parent_index(level)
        assert (up_lo[:, parent] <= lo).all() and (hi <= up_hi[:, parent]).all()


def test_split_step_pieces_cover_every_held_steering_and_start_and_tighten_the_snap(rng):
    g = grid(p=(-11.0, 11.0, 12), theta=(-30.0, 30.0, 12))
    t = linear_table(g, widen=2.5)
    part = t.partition
    assert (multistep.split_graph(t, (1, 1)).matrix() != from_table(t).matrix()).nnz == 0  # (1, 1): the paper's
    lo, hi, valid, owner = multistep.split_step(part.lower, part.upper, t.phi_min, t.phi_max, (3, 5))
    whole_lo, whole_hi, _ = multistep.step_boxes(part.lower, part.upper, t.phi_min, t.phi_max)
    assert valid.all() and owner.shape == (15 * part.n_cells,)
    assert (whole_lo[owner] <= lo).all() and (hi <= whole_hi[owner]).all()  # pieces inside the paper's box
    n = 200
    for c in rng.choice(part.n_cells, 12, replace=False):
        p0 = rng.uniform(part.lower[c, 0], part.upper[c, 0], n)
        t0 = rng.uniform(part.lower[c, 1], part.upper[c, 1], n)
        phi = rng.uniform(t.phi_min[c], t.phi_max[c], n)
        p0[:4], t0[:4] = part.lower[c, 0], part.upper[c, 1]  # corners and the interval's ends too
        phi[:2], phi[2:4] = t.phi_min[c], t.phi_max[c]
        p_end, t_end = control_step(p0, t0, phi)
        mine = np.flatnonzero(owner == c)
        inside = (lo[mine, None, 0] <= p_end) & (p_end <= hi[mine, None, 0])
        inside &= (lo[mine, None, 1] <= t_end) & (t_end <= hi[mine, None, 1])
        assert inside.any(axis=0).all()
    split = multistep.split_graph(t, (2, 8)).matrix()
    paper = from_table(t).matrix()
    assert (split > paper).nnz == 0 and split.nnz < paper.nnz  # a subset, and a strict one here


def test_subdivide_keeps_every_edge_and_bound_and_project_reads_sub_cells_on_the_base_grid():
    g = grid(p=(-11.0, 11.0, 6), theta=(-30.0, 30.0, 5))
    t = linear_table(g, widen=1.0)
    fine, base = multistep.subdivide(t, 2)
    fg = fine.partition.grid
    assert fg.shape == (24, 20) and np.array_equal(fg.p_edges[::4], g.p_edges)
    assert np.array_equal(fg.theta_edges[::4], g.theta_edges) and (np.diff(fg.p_edges) > 0).all()
    assert np.array_equal(fine.phi_min, t.phi_min[base]) and np.array_equal(fine.phi_max, t.phi_max[base])
    fp = fine.partition
    assert (fp.lower >= t.partition.lower[base]).all() and (fp.upper <= t.partition.upper[base]).all()
    assert np.array_equal(np.bincount(base), np.full(g.n_cells, 16))
    # a base cell is reached when one sub-cell is, safe only when all are
    off = t.partition.off_runway()
    reach = np.zeros((1, fp.n_cells), dtype=bool)
    reach[0, 5] = True
    safe = np.ones(fp.n_cells, dtype=bool)
    safe[7] = False
    edges = multistep.base_edges(fine, 1)
    out = multistep.Outcome(edges, p1.P1Result(safe, ~safe, fp.off_runway()), p2.P2Result(reach, -1, np.zeros(1, bool),
                            np.zeros(1, bool)), 0, 0, level=np.zeros(fp.n_cells, np.int64), may_fail=~safe)  # fmt: skip
    got = multistep.project(out, base, g.n_cells, off)
    assert got.p2.reach[0].tolist() == (np.arange(g.n_cells) == base[5]).tolist()
    assert got.p1.safe.tolist() == (np.arange(g.n_cells) != base[7]).tolist()
    assert got.may_fail.sum() == 1 and got.level.tolist() == [0] * g.n_cells


@pytest.mark.parametrize("steps", [2, 3])
def test_the_composed_paper_graph_gives_the_papers_sets_every_m_steps_and_the_same_p1(steps):
    g = grid(theta=(-30.0, 30.0, 24))
    t = linear_table(g, widen=1.5)
    off = t.partition.off_runway()
    one = from_table(t)
    init = p2.initial_set(t.partition, [-10.0, -10.0], [10.0, 10.0])
    paper1, paper2 = p1.solve(one, off), p2.solve(one, init, max_steps=60)
    same1 = multistep.base_edges(t, 1)
    assert np.array_equal(same1.graph.indptr, one.indptr) and np.array_equal(same1.graph.indices, one.indices)
    edges = multistep.base_edges(t, steps)
    r1, r2 = multistep.solve(edges, off, init, max_steps=60)
    assert np.array_equal(r1.safe, paper1.safe) and 0 < r1.safe.sum() < (~off).sum()
    for k in range(r2.reach.shape[0]):
        assert np.array_equal(r2.reach[k], paper2.reach[min(k * steps, paper2.reach.shape[0] - 1)])


@pytest.mark.parametrize(
    ("steps", "max_level", "graph_level", "pieces", "sets_level"),
    [(1, 2, 0, (1, 1), None), (2, 1, 0, (1, 1), None), (3, 1, 0, (1, 1), 2), (1, 1, 1, (2, 4), 3),
     (2, 0, 1, (1, 4), 3), (1, 0, 2, (1, 1), None)],
)  # fmt: skip
def test_closed_loops_stay_in_the_reported_sets_and_on_the_runway_from_safe_cells(
    rng, steps, max_level, graph_level, pieces, sets_level
):
    net = steering_network(rng)
    g = grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16))
    t = _table(net, g)
    part = t.partition
    init = p2.initial_set(part, [-10.0, -10.0], [10.0, 10.0])
    out = multistep.refine_edges(
        t, _engine(net), init, steps=steps, max_level=max_level, max_steps=40, graph_level=graph_level, pieces=pieces,
        sets_level=sets_level,
    )  # fmt: skip
    if sets_level is not None:  # the intersection of the graph's sets and the finer ones, each sound
        graph_only = multistep.refine_edges(
            t, _engine(net), init, steps=steps, max_level=max_level, max_steps=40, graph_level=graph_level,
            pieces=pieces,
        )  # fmt: skip
        finer = multistep.sub_cell_sets(t, init, sets_level, max_steps=40 + steps, pieces=pieces)
        assert out.sets_level == sets_level and out.p2.converged_step >= 0
        for k in range(out.p2.reach.shape[0]):
            g_k = graph_only.p2.reach[min(k, graph_only.p2.reach.shape[0] - 1)]
            f_k = finer.reach[min(steps * k, finer.reach.shape[0] - 1)]
            assert np.array_equal(out.p2.reach[k], g_k & f_k)
        assert out.p2.reach[-1].sum() <= graph_only.p2.reach[-1].sum()
    assert out.stopped == "settled" and (out.rounds > 0 or max_level == 0)
    assert out.p1.safe.shape == out.p2.reach[0].shape == out.level.shape == out.may_fail.shape == (part.n_cells,)
    paper = multistep.solve(multistep.base_edges(t, steps), part.off_runway(), init, max_steps=40)
    assert out.p2.reach[-1].sum() < paper[1].reach[-1].sum()  # it does buy something on this net
    assert out.p1.safe.sum() >= paper[0].safe.sum()
    reach, safe = out.p2.reach, out.p1.safe
    for adversarial in (False, True):
        # many states per cell: the whole grid for P1, the initial region for P2
        n = 30 * part.n_cells
        p0, t0 = rng.uniform(-11.0, 11.0, n), rng.uniform(-30.0, 30.0, n)
        ps, ts = simulate(net, p0, t0, 30, LATENT, rng, adversarial=adversarial)
        start = _cells_of(g, p0, t0)
        from_safe = safe[start]
        assert from_safe.any()
        assert (np.abs(ps[:, from_safe]) <= 10.0).all()
        inside = (np.abs(p0) <= 10.0) & (np.abs(t0) <= 10.0)
        for k in range(1, 30 // steps + 1):
            sets = reach[min(k, reach.shape[0] - 1)]
            cells = _cells_of(g, ps[k * steps, inside], ts[k * steps, inside])
            assert sets[cells].all(), (adversarial, k)


@pytest.mark.parametrize(
    ("steps", "level", "pieces"), [(1, 1, (1, 1)), (2, 0, (1, 1)), (2, 1, (1, 1)), (3, 0, (1, 1)), (1, 0, (3, 8)),
                                   (2, 1, (2, 4))]
)  # fmt: skip
def test_successor_sets_hold_the_exact_ones_and_every_sampled_state(rng, steps, level, pieces):
    net = steering_network(rng, hidden=6)
    g = grid(p=(-11.0, 11.0, 8), theta=(-30.0, 30.0, 8))
    t = _table(net, g)
    cells = np.array([27, 36, 44])
    parents = None
    if level > 0:
        parents = {
            int(c): [(t.phi_min[c : c + 1], t.phi_max[c : c + 1])] + multistep._unbounded(steps - 1) for c in cells
        }
    asked = []

    def engine(lo, hi):
        out = _engine(net)(lo, hi)
        asked.append((lo, hi, out))
        return out

    got = multistep.cell_edges(g, t, cells, level, steps, engine, parents=parents, pieces=pieces)
    # the engine's bounds on every box it was asked about lie outside the attained extremes
    for lo, hi, (b_lo, b_hi) in asked:
        x_lo, x_hi = _oracle(net)(lo, hi)
        assert (b_lo <= x_lo).all() and (x_hi <= b_hi).all()
    # the exact successor sets (attained steering ranges) are inside the reported ones
    exact = multistep.cell_edges(g, t, cells, level, steps, _oracle(net), parents=parents, pieces=pieces)
    got_rows, exact_rows = got[0].toarray(), exact[0].toarray()
    assert (exact_rows <= got_rows).all() and not got[4].any() and not exact[4].any()
    # every sampled closed loop lands in the oracle's sound sets (widened by the solver's tolerance) and ours
    sound = multistep.cell_edges(g, t, cells, level, steps, _oracle(net, SOLVER_TOL), parents=parents, pieces=pieces)
    sound = sound[0].toarray()
    part = t.partition
    n = 400
    for j, c in enumerate(cells):
        p0 = rng.uniform(part.lower[c, 0], part.upper[c, 0], n)
        t0 = rng.uniform(part.lower[c, 1], part.upper[c, 1], n)
        for adversarial in (False, True):
            ps, ts = simulate(net, p0, t0, steps, LATENT, rng, adversarial=adversarial)
            landed = _cells_of(g, ps[-1], ts[-1])
            assert sound[j, landed].all() and got_rows[j, landed].all()


def _law(widen):
    """Sound steering bounds of φ = −0.74 p − 0.44 θ ± widen over boxes (a stand-in engine)."""

    def bounds_fn(lo, hi):
        return -0.74 * hi[:, 0] - 0.44 * hi[:, 1] - widen, -0.74 * lo[:, 0] - 0.44 * lo[:, 1] + widen

    return bounds_fn


def test_the_budget_stops_refinement_and_what_was_refined_is_kept():
    g = grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16))
    t = linear_table(g, widen=1.0)
    init = p2.initial_set(t.partition, [-10.0, -10.0], [10.0, 10.0])
    ticks = iter(range(10**6))
    full = multistep.refine_edges(t, _law(1.0), init, steps=2, max_level=2, batch=8)
    assert full.stopped == "settled" and full.rounds > 3
    none = multistep.refine_edges(t, _law(1.0), init, steps=2, budget=0.0, clock=lambda: next(ticks))
    assert none.stopped == "budget" and none.rounds == 0 and none.boxes == 0
    part = multistep.refine_edges(t, _law(1.0), init, steps=2, max_level=2, batch=8, budget=30.0,
                                  clock=lambda: next(ticks))  # fmt: skip
    assert part.stopped == "budget" and 0 < part.rounds < full.rounds
    base = multistep.solve(multistep.base_edges(t, 2), t.partition.off_runway(), init, max_steps=50)
    assert part.p2.reach[-1].sum() <= base[1].reach[-1].sum() and part.p1.safe.sum() >= base[0].safe.sum()


def test_too_many_unrolled_edges_are_refused_before_they_are_built():
    g = grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16))
    fine, _ = multistep.subdivide(linear_table(g, widen=2.0), 2)
    with pytest.raises(ProblemError, match="8-step edges over 4096 cells would hold about"):
        multistep.base_edges(fine, 8)


def test_the_automatic_graph_level_is_the_finest_whose_edges_fit(monkeypatch):
    g = grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16))
    t = linear_table(g, widen=2.0)
    init = p2.initial_set(t.partition, [-10.0, -10.0], [10.0, 10.0])
    fits = {}
    for level in (2, 1, 0):
        one = multistep.base_edges(multistep.subdivide(t, level)[0], 1).graph
        fits[level] = one.n_edges * (one.n_edges / one.n_cells) ** 2
    limit = (fits[1] + fits[2]) / 2  # level 2's three-step edges do not fit, level 1's do
    monkeypatch.setattr(multistep, "MAX_EDGES", limit)
    out = multistep.refine_edges(t, _law(2.0), init, steps=3, budget=0.0, graph_level=None)
    assert out.graph_level == 1
    same = multistep.refine_edges(t, _law(2.0), init, steps=3, budget=0.0, graph_level=1)
    assert np.array_equal(out.p2.reach, same.p2.reach) and np.array_equal(out.p1.safe, same.p1.safe)
    with pytest.raises(ProblemError, match="3-step edges"):
        multistep.refine_edges(t, _law(2.0), init, steps=3, budget=0.0, graph_level=2)
    assert multistep.refine_edges(t, _law(2.0), init, steps=1, budget=0.0, graph_level=None).graph_level == 2


@pytest.mark.parametrize(
    ("level", "pieces", "grid_exit", "margin"),
    [(0, (1, 1), "clamp", 0.0), (1, (2, 4), "clamp", 0.0), (2, (1, 1), "clamp", 0.0), (1, (2, 8), "fail", 0.01)],
)
def test_sub_cell_sets_are_the_sets_of_the_sub_cell_graph(level, pieces, grid_exit, margin):
    """Propagating the sets themselves gives what P2 gives on the subdivided table's graph, step for step (with
    cells without bounds, and bounds the corner rule cannot use, among them)."""
    g = grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16))
    t = linear_table(g, widen=1.5)
    phi_min, phi_max = t.phi_min.copy(), t.phi_max.copy()
    phi_min[[5, 200]] = np.nan  # no bounds: off the initial region's paths, then on them
    phi_max[[5, 200]] = np.nan
    phi_max[3] = 95.0  # unusable: |φ| ≥ 90°
    t = ControlTable(t.partition, phi_min, phi_max, t.gap_min, t.gap_max, t.converged)
    for lower, upper in (([-10.0, -10.0], [10.0, 10.0]), ([2.0, 0.0], [4.0, 5.0]), ([-1.0, -1.0], [1.0, 1.0])):
        init = p2.initial_set(t.partition, lower, upper)
        got = multistep.sub_cell_sets(t, init, level, max_steps=30, pieces=pieces, grid_exit=grid_exit, margin=margin)
        fine, base = multistep.subdivide(t, level)
        want = p2.solve(
            multistep.split_graph(fine, pieces, grid_exit=grid_exit, margin=margin), init[base], max_steps=30
        )
        assert got.converged_step == want.converged_step
        assert np.array_equal(got.reach, np.stack([np.bincount(base, weights=r, minlength=g.n_cells) > 0
                                                   for r in want.reach]))  # fmt: skip
        assert np.array_equal(got.left_grid, want.left_grid)
        assert np.array_equal(got.reached_unknown, want.reached_unknown)
