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
