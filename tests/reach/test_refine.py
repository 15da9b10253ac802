"""Refinement: only inconclusive cells are split and verified, safety only grows, and the mixed-size
partition gives the paper's answer (its kd-tree with the same leaves split) and keeps simulated trajectories
on the runway."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from verigan._errors import ProblemError
from verigan.reach import p1, refine
from verigan.reach.cells import Partition
from verigan.reach.dynamics import SUBSTEPS, substep
from verigan.reach.successors import from_table

from . import _reference as ref
from ._tables import affine_network, corner_bounds, grid, verified_table
from .test_p1 import _cell_of


def _p1(table):
    return p1.solve(from_table(table), table.partition.off_runway()).safe


def test_split_cells_geometry():
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 2))
    part = Partition.from_grid(g)
    new_part, parent, new = refine.split_cells(part, np.array([1, 6]))
    assert new_part.n_cells == 8 - 2 + 8 and new.sum() == 8
    np.testing.assert_array_equal(parent[~new], [0, 2, 3, 4, 5, 7])
    for c in (1, 6):
        sub = parent == c
        assert np.isclose(new_part.areas()[sub].sum(), part.areas()[c])
        assert (new_part.lower[sub].min(0) == part.lower[c]).all() and (
            new_part.upper[sub].max(0) == part.upper[c]
        ).all()
        assert (new_part.base[sub] == c).all()
    mid = (part.lower[1] + part.upper[1]) / 2
    assert {tuple(x) for x in new_part.lower[parent == 1]} == {
        (part.lower[1, 0], part.lower[1, 1]),
        (mid[0], part.lower[1, 1]),
        (part.lower[1, 0], mid[1]),
        (mid[0], mid[1]),
    }


def test_refinement_only_grows_the_safe_set(rng):
    g = grid(p=(-11, 11, 16), theta=(-30, 30, 16))
    net = affine_network(latent_weight=2.0)
    table = verified_table(g, net)
    safe = _p1(table)
    share = refine.safe_area_share(table.partition, safe)
    for _ in range(2):
        corner_bounds.calls.clear()
        step = refine.refine_round(table, safe, net, control_bounds_fn=corner_bounds)
        inconclusive = np.flatnonzero(~safe & ~table.partition.off_runway())
        np.testing.assert_array_equal(step.split, inconclusive)
        assert corner_bounds.calls == [4 * inconclusive.size] == [step.verified]  # only the new sub-cells
        new_safe = _p1(step.table)
        _, parent, _ = refine.split_cells(table.partition, step.split)
        assert new_safe[safe[parent]].all()  # what was safe stays safe
        new_share = refine.safe_area_share(step.table.partition, new_safe)
        assert new_share > share
        table, safe, share = step.table, new_safe, new_share
    # simulation from the refined safe cells, steering anywhere within the bounds of the cell the state is in
    part = table.partition
    c = rng.choice(np.flatnonzero(safe), 300)
    p = rng.uniform(part.lower[c, 0], part.upper[c, 0])
    theta = rng.uniform(part.lower[c, 1], part.upper[c, 1])
    for _ in range(25):
        c = _cell_of(part, p, theta, rng)
        assert safe[c].all()
        phi = rng.uniform(table.phi_min[c, None], table.phi_max[c, None], (c.size, SUBSTEPS))
        for k in range(SUBSTEPS):
            p, theta = substep(p, theta, phi[:, k])
        assert (np.abs(p) <= 10).all()


def test_refined_p1_matches_the_papers_kd_tree():
    g = grid(p=(-12, 12, 16), theta=(-32, 32, 16))
    net = affine_network(latent_weight=2.0)
    table = verified_table(g, net)
    step = refine.refine_round(table, _p1(table), net, control_bounds_fn=corner_bounds)
    rt = step.table
    safe = _p1(rt)
    root, leaves = ref.build([-12.0, -32.0], [12.0, 32.0], [1.5, 4.0])
    split = {tuple(table.partition.lower[c]) for c in step.split}
    for leaf in leaves:
        if tuple(leaf.lower) in split:
            ref.split_node(leaf, 0)
            ref.split_node(leaf.left, 1)
            ref.split_node(leaf.right, 1)
    leaves, stack = [], [root]
    while stack:
        node = stack.pop()
        if node.is_leaf():
            node.index = len(leaves)
            leaves.append(node)
        else:
            stack += [node.left, node.right]
    key = {
        (tuple(lo), tuple(hi)): c for c, (lo, hi) in enumerate(zip(rt.partition.lower, rt.partition.upper, strict=True))
    }
    cell = np.array([key[(tuple(lf.lower), tuple(lf.upper))] for lf in leaves])
    assert len(leaves) == rt.partition.n_cells
    succ = ref.successors(root, leaves, rt.phi_min[cell], rt.phi_max[cell])
    np.testing.assert_array_equal(safe[cell], ref.model_check(leaves, succ))
    assert safe.sum() > _p1(table).sum()


def test_selection_order_and_bounds_intersection():
    g = grid(p=(-11, 11, 8), theta=(-30, 30, 8))
    net = affine_network(latent_weight=2.0)
    table = verified_table(g, net)
    safe = _p1(table)
    k = int(np.flatnonzero(~safe & ~table.partition.off_runway())[-1])
    table.phi_min[k] = table.phi_max[k] = np.nan  # unknown: selected first
    which = refine.select_cells(table, _p1(table), max_cells=1)
    assert which.tolist() == [k]

    # a verifier that cannot bound a sub-cell (NaN) leaves the parent's bounds; looser bounds are intersected
    def loose(network, lower, upper, **kw):
        n = lower.shape[0]
        return SimpleNamespace(
            phi_min=np.full(n, -80.0),
            phi_max=np.full(n, np.nan),
            gap_min=np.zeros(n),
            gap_max=np.zeros(n),
            converged=np.zeros(n, dtype=bool),
        )

    j = int(np.flatnonzero(~safe & ~table.partition.off_runway())[0])
    step = refine.refine_round(table, safe, net, control_bounds_fn=loose, max_cells=2)
    _, parent, new = refine.split_cells(table.partition, step.split)
    sub = new & (parent == j)
    assert (step.table.phi_min[sub] == table.phi_min[j]).all() and (step.table.phi_max[sub] == table.phi_max[j]).all()

    def wrong(network, lower, upper, **kw):
        n = lower.shape[0]
        return SimpleNamespace(
            phi_min=np.full(n, 85.0),
            phi_max=np.full(n, 86.0),
            gap_min=np.zeros(n),
            gap_max=np.zeros(n),
            converged=np.ones(n, dtype=bool),
        )

    with pytest.raises(ProblemError, match="disjoint from its parent's"):
        refine.refine_round(table, safe, net, control_bounds_fn=wrong, max_cells=2)


def test_refine_round_with_the_verifier_on_the_published_network(rng):
    from tests._shared import published
    from verigan.networks.nnet import load_nnet
    from verigan.reach.cells import ControlTable, Grid

    path = published("full_mlp_supervised.nnet")
    try:
        from verigan.optimize import control_bounds
    except ImportError:
        pytest.skip("verigan.optimize.control_bounds is not available yet")
    net = load_nnet(path, normalization="ignore", input_scale=(1, 1, 6.366468343804353, 17.248858791583547))
    net = net.then_affine(np.array([[-0.74, -0.44]]))
    g = Grid(np.array([0.0, 0.5, 1.0]), np.array([2.0, 3.0]))
    part = Partition.from_grid(g)
    # cell 0: not computed; cell 1: wide stand-in bounds ±20° (checked by sampling below)
    lo, hi = np.array([np.nan, -20.0]), np.array([np.nan, 20.0])
    table = ControlTable(part, lo, hi, lo.copy(), hi.copy(), np.zeros(2, dtype=bool))
    calls = []

    def verifier(*args, **kwargs):
        calls.append(args[1].shape[0])
        return control_bounds(*args, **kwargs)

    step = refine.refine_round(table, np.zeros(2, dtype=bool), net, control_bounds_fn=verifier, max_splits=0)
    sub = step.table
    assert calls == [8] and step.verified == 8
    _, parent, _ = refine.split_cells(part, step.split)
    # without splits the bounds are far wider than 90°: unknown under the uncomputed parent, else the parent's
    assert np.isnan(sub.phi_min[parent == 0]).all()
    np.testing.assert_array_equal(sub.phi_min[parent == 1], -20.0)
    z = rng.uniform(-0.8, 0.8, (200, 2))
    for c in np.flatnonzero(parent == 1):
        s = rng.uniform(sub.partition.lower[c], sub.partition.upper[c], (200, 2))
        phi = net.evaluate(np.concatenate([z, s], axis=1))[:, 0]
        assert (np.abs(phi) < 20).all()  # the stand-in parent bounds hold (so the test itself is sound)
