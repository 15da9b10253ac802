"""Branch and bound: the certified interval contains the exact optimum (MILP), and `converged` never lies."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests._milp import SOLVER_TOL, milp_maximum
from tests._nets import random_network
from verigan import InputError
from verigan.networks import Network
from verigan.optimize import maximize
from verigan.optimize.bab import BRANCHING, branching_score


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    branching=st.sampled_from(BRANCHING),
    alpha_steps=st.sampled_from([0, 5]),
)
def test_interval_contains_milp_optimum_and_is_within_tol(seed, branching, alpha_steps):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 8, 8, 1])
    lo = rng.uniform(-1, 0, (3, 3))
    hi = lo + rng.uniform(0.1, 1.0, (3, 3))
    c = rng.choice([-1.0, 1.0], size=(3, 1))
    r = maximize(net, lo, hi, c, tol=1e-4, max_splits=3000, branching=branching, alpha_steps=alpha_steps)
    for i in range(3):
        exact = milp_maximum(net, lo[i], hi[i], c[i])
        assert r.value[i] <= exact + SOLVER_TOL and exact <= r.bound[i] + 1e-9
        if r.converged[i]:
            assert r.bound[i] - exact <= 1e-4 + SOLVER_TOL
        # the reported point attains the reported value
        x = r.point[i]
        assert np.all(lo[i] <= x) and np.all(x <= hi[i])
        assert abs(net.evaluate(x) @ c[i] - r.value[i]) <= 1e-9
    assert r.converged.mean() >= 2 / 3


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), max_splits=st.integers(0, 30), tol=st.sampled_from([1e-6, 1e-4, 1e-2]))
def test_converged_flag_is_honest_under_small_budgets(seed, max_splits, tol):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [2, 16, 16, 1])
    lo = rng.uniform(-2, 0, (4, 2))
    hi = lo + 2.0
    r = maximize(net, lo, hi, np.ones(1), tol=tol, max_splits=max_splits)
    assert np.all(r.converged == (r.bound - r.value <= tol))
    assert np.all(r.n_splits <= max_splits)
    x = lo[:, None, :] + (hi - lo)[:, None, :] * rng.uniform(size=(4, 4000, 2))
    sampled = net.evaluate(x)[..., 0].max(axis=1)
    assert np.all(sampled <= r.bound)
    assert np.all(r.value <= sampled + 1e-9) or np.all(r.value <= r.bound)


def test_affine_network_converges_without_splitting(rng):
    w = rng.normal(size=(1, 3))
    net = Network((w,), (np.array([0.5]),))
    lo, hi = -np.ones((2, 3)), np.ones((2, 3))
    r = maximize(net, lo, hi, np.array([[1.0], [-1.0]]), tol=1e-6)
    np.testing.assert_allclose(r.value, [np.abs(w).sum() + 0.5, np.abs(w).sum() - 0.5], atol=1e-12)
    assert r.converged.all() and np.all(r.n_splits == 0)
    assert np.all(r.bound - r.value <= 1e-6)


def test_gradient_ascent_raises_the_value_of_problems_stopping_short(rng, monkeypatch):
    """Problems out of budget climb from their best point: the value rises, stays attained at the point, and
    never passes the exact maximum; without the ascent it is lower on some problem (the test can fail)."""
    import verigan.optimize.bab as bab

    net = random_network(rng, [2, 24, 24, 1])
    lo, hi = rng.uniform(-2, 0, (8, 2)), rng.uniform(0.5, 2, (8, 2))
    climbed = maximize(net, lo, hi, np.ones(1), tol=1e-9, max_splits=2)
    monkeypatch.setattr(bab, "ASCENT_STEPS", 0)
    plain = maximize(net, lo, hi, np.ones(1), tol=1e-9, max_splits=2)
    assert np.all(climbed.value >= plain.value) and np.any(climbed.value > plain.value + 1e-6)
    np.testing.assert_allclose(net.evaluate(climbed.point)[:, 0], climbed.value, rtol=0, atol=1e-12)
    assert np.all((lo <= climbed.point) & (climbed.point <= hi))
    for i in range(8):
        exact = milp_maximum(net, lo[i], hi[i], np.ones(1))
        assert climbed.value[i] <= exact + SOLVER_TOL and exact <= climbed.bound[i] + 1e-9


def test_more_splits_never_loosen_the_bound(rng):
    net = random_network(rng, [2, 24, 24, 1])
    lo, hi = -np.ones((5, 2)), np.ones((5, 2))
    loose = maximize(net, lo, hi, np.ones(1), tol=1e-9, max_splits=10)
    tight = maximize(net, lo, hi, np.ones(1), tol=1e-9, max_splits=400)
    assert np.all(tight.bound <= loose.bound + 1e-9)
    assert np.all(tight.value >= loose.value - 1e-9)


def test_mixed_branching_weighs_both_sensitivities_equally():
    attribution = np.array([[3.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    smear = np.array([[0.0, 2.0, 2.0], [1.0, 3.0, 0.0]])
    score = branching_score("mixed", attribution, smear)
    # shares: (0.75, 0.25, 0) + (0, 0.5, 0.5); a box without relaxation error goes by its smear alone
    np.testing.assert_allclose(score, [[0.75, 0.75, 0.5], [0.25, 0.75, 0.0]])
    assert BRANCHING[0] == "mixed"


def test_bad_arguments():
    net = Network((np.ones((1, 2)),), (np.zeros(1),))
    with pytest.raises(InputError, match="branching"):
        maximize(net, np.zeros((1, 2)), np.ones((1, 2)), np.ones(1), branching="random")
    with pytest.raises(InputError, match="tol"):
        maximize(net, np.zeros((1, 2)), np.ones((1, 2)), np.ones(1), tol=0)


def test_inheritance_slots_are_reused_and_hand_back_what_was_put():
    from verigan.optimize.bab import _Inheritance

    store = _Inheritance(11)  # live masks of 11 bits: two packed bytes, the last one partial
    slopes = np.linspace(0, 255, 33).astype(np.uint8).reshape(3, 11)  # slopes in 1/255
    live = np.arange(33).reshape(3, 11) % 3 == 0
    a = store.put(slopes[:2], live[:2])
    b = store.put(slopes[2:], live[2:])
    assert len(set(a) | set(b)) == 3
    got_slopes, got_live = store.take(a[::-1])
    np.testing.assert_array_equal(got_slopes, slopes[1::-1])
    np.testing.assert_array_equal(got_live, live[1::-1])
    c = store.put(np.zeros((2, 11), dtype=np.uint8), np.ones((2, 11), dtype=bool))
    assert set(c) == set(a) and store.rows.shape[0] <= 4  # freed slots come back before the store grows
    np.testing.assert_array_equal(store.take(b)[1], live[2:])
    np.testing.assert_array_equal(store.take(c)[1], np.ones((2, 11), dtype=bool))
