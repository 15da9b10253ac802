"""Dynamics: the substep formulas, and soundness of the corner rule (property test, switching steering)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from verigan._errors import ProblemError
from verigan.reach.dynamics import SUBSTEPS, control_step, substep, successor_boxes


def test_substep_formulas():
    p, theta = substep(np.float64(1.0), np.float64(30.0), np.float64(45.0))
    assert p == pytest.approx(1.0 + 5 * 0.05 * 0.5, abs=1e-15)
    assert theta == pytest.approx(30.0 + np.degrees(1.0 * 0.05 * 1.0), abs=1e-13)


def test_straight_ahead_drifts_at_five_sin_theta():
    theta = np.array([-20.0, 0.0, 3.0, 45.0])
    p, t = control_step(np.zeros(4), theta, np.zeros(4))
    np.testing.assert_array_equal(t, theta)  # tan 0 = 0: the heading never changes
    np.testing.assert_allclose(p, 5.0 * np.sin(np.radians(theta)), rtol=1e-14, atol=0)


def test_constant_turn_rate():
    # θ grows by rad2deg(tan φ) per second while the steering is held
    _, t = control_step(np.float64(0.0), np.float64(-10.0), np.float64(20.0))
    assert t == pytest.approx(-10.0 + np.degrees(np.tan(np.radians(20.0))), rel=1e-14)


@st.composite
def cells_and_runs(draw):
    p0 = draw(st.floats(-12, 12))
    theta0 = draw(st.floats(-35, 30))
    wp = draw(st.floats(0, 3))
    wt = draw(st.floats(0, 5))
    f0 = draw(st.floats(-30, 20))
    wf = draw(st.floats(0, 10))
    seed = draw(st.integers(0, 2**32 - 1))
    return np.array([p0, theta0]), np.array([p0 + wp, theta0 + wt]), f0, f0 + wf, seed


@settings(max_examples=200, deadline=None)
@given(cells_and_runs())
def test_successor_box_contains_switching_trajectories(case):
    lower, upper, phi_min, phi_max, seed = case
    rng = np.random.default_rng(seed)
    nl, nu = successor_boxes(lower[None], upper[None], np.array([phi_min]), np.array([phi_max]))
    n = 64
    p = rng.uniform(lower[0], upper[0], n)
    theta = rng.uniform(lower[1], upper[1], n)
    # corners and edges of the cell too, with the extreme steering
    p[:4] = [lower[0], upper[0], lower[0], upper[0]]
    theta[:4] = [lower[1], upper[1], upper[1], lower[1]]
    levels = rng.uniform(phi_min, phi_max, (n, SUBSTEPS))
    levels[:2] = [[phi_min], [phi_max]]
    levels[4:8] = rng.choice([phi_min, phi_max], (4, SUBSTEPS))  # bang-bang steering switching at substeps
    for k in range(SUBSTEPS):
        p, theta = substep(p, theta, levels[:, k])
    assert (p >= nl[0, 0]).all() and (p <= nu[0, 0]).all()
    assert (theta >= nl[0, 1]).all() and (theta <= nu[0, 1]).all()
    # the corners are attained: the box is tight
    assert p[0] == nl[0, 0] and theta[0] == nl[0, 1] and p[1] == nu[0, 0] and theta[1] == nu[0, 1]


def test_successor_boxes_vectorised_unknown_and_margin():
    lower = np.array([[0.0, 0.0], [1.0, 5.0], [2.0, -5.0]])
    upper = lower + [0.5, 1.0]
    phi_min = np.array([-1.0, np.nan, -3.0])
    phi_max = np.array([1.0, 2.0, np.inf])
    nl, nu = successor_boxes(lower, upper, phi_min, phi_max)
    p, t = control_step(lower[0, 0], lower[0, 1], -1.0)
    assert (nl[0] == [p, t]).all()
    assert np.isnan(nl[1:]).all() and np.isnan(nu[1:]).all()
    ml, mu = successor_boxes(lower, upper, phi_min, phi_max, margin=1e-9)
    np.testing.assert_array_equal(ml[0], nl[0] - 1e-9)
    np.testing.assert_array_equal(mu[0], nu[0] + 1e-9)


def test_refuses_where_monotonicity_fails():
    lower, upper = np.array([[0.0, 0.0], [0.0, -80.0]]), np.array([[1.0, 1.0], [1.0, -75.0]])
    with pytest.raises(ProblemError, match=r"1 cell\(s\) have steering bounds outside \(-90°, 90°\)"):
        successor_boxes(lower, upper, np.array([-1.0, -1.0]), np.array([90.0, 1.0]))
    # θ from -80° turning hard left passes -90° within the step
    with pytest.raises(ProblemError, match=r"reach headings \|θ\| ≥ 90°.*θ ∈ \[-80, -75\]°"):
        successor_boxes(lower, upper, np.array([-1.0, -20.0]), np.array([1.0, 1.0]))
    # an unknown cell is not checked (it fails P1 anyway)
    successor_boxes(lower, upper, np.array([-1.0, np.nan]), np.array([1.0, np.nan]))
