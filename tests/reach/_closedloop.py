"""A small steering network for closed-loop tests and a closed-loop simulator with the taxi dynamics."""

from __future__ import annotations

import numpy as np

from verigan.networks import Network
from verigan.reach.dynamics import control_step


def steering_network(rng, hidden: int = 8, wobble: float = 1.5) -> Network:
    """(z1, z2, p m, θ deg) -> φ deg: the paper's law −0.74 p − 0.44 θ plus a small random ReLU term in z and s.

    The law passes through the hidden layer exactly (x = relu(x) − relu(−x)), so the closed loop is stable and
    the latent moves φ by about ``wobble`` degrees.
    """
    w_pass = np.zeros((4, 4))
    w_pass[0, 2], w_pass[1, 2], w_pass[2, 3], w_pass[3, 3] = 1.0, -1.0, 1.0, -1.0
    w_rand = rng.normal(0, 1.0, (hidden, 4)) * np.array([1.0, 1.0, 0.2, 0.05])
    w1 = np.concatenate([w_pass, w_rand])
    b1 = np.concatenate([np.zeros(4), rng.normal(0, 0.3, hidden)])
    law = np.array([-0.74, 0.74, -0.44, 0.44])
    w2 = np.concatenate([law, wobble * rng.normal(0, 1.0, hidden) / np.sqrt(hidden)])[None]
    return Network((w1, w2), (b1, np.zeros(1)))


def simulate(network: Network, p, theta, n_steps: int, latent_bound: float, rng, *, adversarial: bool) -> tuple:
    """States (n_steps + 1, N) of closed loops from (p, θ) ((N,) each), one latent per state per step.

    Random latents are uniform in the latent box; adversarial ones pick, per state and step, the corner of the
    latent box giving the smallest or the largest φ (alternating in blocks), pushing the loop to the extremes.
    """
    ps, ts = [np.asarray(p, float)], [np.asarray(theta, float)]
    corners = latent_bound * np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=float)
    for t in range(n_steps):
        n = ps[-1].size
        if adversarial:
            phis = np.stack(
                [network.evaluate(np.column_stack([np.tile(c, (n, 1)), ps[-1], ts[-1]]))[:, 0] for c in corners]
            )
            pick_max = ((np.arange(n) + t // 3) % 2).astype(bool)
            phi = np.where(pick_max, phis.max(axis=0), phis.min(axis=0))
        else:
            z = rng.uniform(-latent_bound, latent_bound, (n, 2))
            phi = network.evaluate(np.column_stack([z, ps[-1], ts[-1]]))[:, 0]
        p_next, t_next = control_step(ps[-1], ts[-1], phi)
        ps.append(p_next)
        ts.append(t_next)
    return np.stack(ps), np.stack(ts)
