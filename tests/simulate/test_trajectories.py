"""Closed-loop simulation: exact trajectories for known controllers, seeded observers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from verigan._errors import InputError
from verigan.networks import Network
from verigan.simulate import generated_observer, rendered_observer, simulate


def _state_reader():
    """A controller that reads (p, θ) from pixels 0 and 1, and an observer that writes them there."""
    w = np.zeros((2, 128))
    w[0, 0] = w[1, 1] = 1.0
    controller = Network((w,), (np.zeros(2),))

    def observe(states, step):
        images = np.zeros((len(states), 128))
        images[:, :2] = states[:, :2]
        return images

    return controller, observe


def _reference(p, theta, down, seconds, gains=(-0.74, -0.44)):
    """The paper's loop, written out in scalars: the controller sees the true state."""
    v, length, dt = 5.0, 5.0, 0.05
    ps, thetas, downs = [p], [theta], [down]
    for _ in range(seconds):
        phi = gains[0] * p + gains[1] * theta
        for _ in range(20):
            p, theta, down = (
                p + v * dt * math.sin(math.radians(theta)),
                theta + math.degrees(v / length * dt * math.tan(math.radians(phi))),
                down + v * dt * math.cos(math.radians(theta)),
            )
            ps.append(p)
            thetas.append(theta)
            downs.append(down)
    return np.array(ps), np.array(thetas), np.array(downs)


def test_true_state_controller_follows_the_analytical_loop():
    controller, observe = _state_reader()
    starts = np.linspace(-8, 8, 5)
    t = simulate(controller, observe, starts, theta0=[0, 5, -5, 10, 0], downtrack0=322.0, duration=25)
    assert t.p.shape == (5, 501) and t.control_time.shape == (25,)
    np.testing.assert_allclose(t.time[-1], 25.0)
    for i, (p0, th0) in enumerate(zip(starts, [0, 5, -5, 10, 0], strict=True)):
        p, theta, down = _reference(p0, th0, 322.0, 25)
        np.testing.assert_allclose(t.p[i], p, atol=1e-9)
        np.testing.assert_allclose(t.theta[i], theta, atol=1e-9)
        np.testing.assert_allclose(t.downtrack[i], down, atol=1e-9)
    np.testing.assert_allclose(t.p_hat, t.p_true)
    np.testing.assert_allclose(t.p_true, t.p[:, :-1:20])
    np.testing.assert_allclose(t.phi, -0.74 * t.p_true - 0.44 * t.theta_true)
    assert np.all(np.abs(t.p[:, -1]) < np.abs(starts) / 2 + 0.5)  # the paper's law steers to the centreline


def test_zero_steering_is_a_straight_line():
    controller = Network((np.zeros((2, 128)),), (np.zeros(2),))
    t = simulate(controller, lambda s, k: np.zeros((len(s), 8, 16)), [1.0, -2.0], theta0=[3.0, -7.0], duration=4)
    np.testing.assert_allclose(t.theta, np.broadcast_to([[3.0], [-7.0]], t.theta.shape))
    for i, (p0, th0) in enumerate(((1.0, 3.0), (-2.0, -7.0))):
        np.testing.assert_allclose(t.p[i], p0 + 5.0 * t.time * math.sin(math.radians(th0)), atol=1e-12)
        np.testing.assert_allclose(t.downtrack[i], 322.0 + 5.0 * t.time * math.cos(math.radians(th0)), atol=1e-9)


def test_generated_observer_draws_fresh_latents_in_the_box():
    g = Network((np.eye(4),), (np.zeros(4),))  # "image" = (z1, z2, p, θ)
    states = np.array([[1.0, 2.0, 300.0], [3.0, 4.0, 310.0]])
    a, b = generated_observer(g, latent_bound=0.8, seed=5), generated_observer(g, latent_bound=0.8, seed=5)
    first, again = a(states, 0), b(states, 0)
    np.testing.assert_array_equal(first, again)
    second = a(states, 1)
    assert np.all(np.abs(first[:, :2]) <= 0.8) and not np.allclose(first[:, :2], second[:, :2])
    np.testing.assert_array_equal(first[:, 2:], states[:, :2])
    with pytest.raises(InputError):
        generated_observer(g, latent_bound=0.0, seed=1)


def test_rendered_observer_is_seeded():
    states = np.array([[0.0, 0.0, 330.0], [5.0, 10.0, 400.0]])
    one, two = rendered_observer(3)(states, 0), rendered_observer(3)(states, 0)
    assert one.shape == (2, 8, 16)
    np.testing.assert_array_equal(one, two)
    assert np.all((one >= 0) & (one <= 1))


def test_simulate_errors():
    controller, observe = _state_reader()
    with pytest.raises(InputError, match="control_period"):
        simulate(controller, observe, [0.0], control_period=0.07)
    with pytest.raises(InputError, match="duration"):
        simulate(controller, observe, [0.0], duration=2.5)
    with pytest.raises(InputError, match="pixels"):
        simulate(controller, lambda s, k: np.zeros((len(s), 10)), [0.0], duration=1)
