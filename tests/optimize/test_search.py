"""`Search`: one frozen object for the branch-and-bound settings, its allowed values declared once."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests._nets import random_network
from verigan.optimize import Search, control_bounds, maximize
from verigan.optimize.search import RULES, SearchError


def test_every_field_has_a_rule_and_each_rule_refuses_its_bad_values():
    assert set(RULES) == {f.name for f in dataclasses.fields(Search)}
    bad = {
        "tol": [0.0, -1.0, math.inf, math.nan],
        "max_splits": [-1, 2.5],
        "branching": ["deepest"],
        "alpha_steps": [-1],
        "batch_size": [1, 0],
        "max_active": [0],
        "splits_per_round": [0],
    }
    for field, values in bad.items():
        for value in values:
            with pytest.raises(SearchError, match=field) as e:
                Search(**{field: value})
            assert e.value.field == field
    assert Search(splits_per_round=None).splits_per_round is None
    with pytest.raises(SearchError, match="tol"):
        Search().replace(tol=0.0)


def test_maximize_and_control_bounds_take_the_search_whole_or_by_field(rng):
    net = random_network(rng, [4, 6, 1])
    lo, hi = -np.ones((3, 4)), np.ones((3, 4))
    s = Search(tol=1e-3, max_splits=6, branching="widest", alpha_steps=0)
    a = maximize(net, lo, hi, [1.0], s)
    b = maximize(net, lo, hi, [1.0], tol=1e-3, max_splits=6, branching="widest", alpha_steps=0)
    np.testing.assert_array_equal(a.bound, b.bound)
    np.testing.assert_array_equal(a.n_splits, b.n_splits)
    cells_lo, cells_hi = np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[1.0, 1.0], [2.0, 2.0]])
    c = control_bounds(net, cells_lo, cells_hi, s)
    d = control_bounds(net, cells_lo, cells_hi, Search(), tol=1e-3, max_splits=6, branching="widest", alpha_steps=0)
    np.testing.assert_array_equal(c.phi_max, d.phi_max)
    with pytest.raises(TypeError, match="unknown search setting"):
        maximize(net, lo, hi, [1.0], s, tolerance=1.0)


def test_the_shared_steps_select_and_bisect(rng):
    """`select_per_owner` takes each owner's lowest keys within its allowance (ties in row order); `bisect`
    halves each box at the middle of its chosen input, lower halves first."""
    from verigan.optimize.bab import bisect, select_per_owner

    owner = rng.integers(0, 5, 40)
    key = rng.integers(0, 6, 40).astype(float)
    allowance = np.array([0, 1, 2, 3, 40])
    got = select_per_owner(key, owner, allowance)
    want = [i for o in range(5) for i in sorted(np.flatnonzero(owner == o), key=lambda i: (key[i], i))[: allowance[o]]]
    assert got.tolist() == want
    lo, hi = np.zeros((2, 3)), np.array([[1.0, 2.0, 4.0], [8.0, 1.0, 1.0]])
    child_lo, child_hi = bisect(lo, hi, np.array([2, 0]))
    np.testing.assert_array_equal(child_hi[:2], [[1.0, 2.0, 2.0], [4.0, 1.0, 1.0]])
    np.testing.assert_array_equal(child_lo[2:], [[0.0, 0.0, 2.0], [4.0, 0.0, 0.0]])
    np.testing.assert_array_equal(child_lo[:2], lo)
    np.testing.assert_array_equal(child_hi[2:], hi)
