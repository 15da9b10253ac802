"""Closed-loop taxi trajectories with the controller seeing rendered or generated images (the paper's Fig. 7).

One loop, `simulate`: every control period (1 s) the controller sees an observation of the current state,
predicts (p̂ m, θ̂ deg), steers φ = c1·p̂ + c2·θ̂ (degrees; the paper's c = (−0.74, −0.44)), and φ is held for the
substeps of `verigan.reach.dynamics` (dt = 0.05 s, v = 5 m/s, L = 5 m):

    p ← p + v·dt·sin θ,   θ ← θ + rad2deg((v/L)·dt·tan φ),   downtrack ← downtrack + v·dt·cos θ.

Where the observation comes from is an argument, an ``observe(states (K, 3), step) -> images (K, 8, 16)``
callable: `rendered_observer` (the runway renderer, seeded) or `generated_observer` (the generator with a
fresh latent z ~ U[−b, b]² per start and step). Running both from the same starts shows whether the generator
stands in for the camera in closed loop, which the verification assumes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verigan._errors import InputError
from verigan._typing import Array
from verigan.networks.network import Network
from verigan.reach import dynamics

PAPER_COEFFS = dynamics.PAPER_COEFFS

Observe = Callable[[Array, int], np.ndarray]


@dataclass(frozen=True)
class Trajectories:
    """K closed-loop runs, sampled at every substep and at every control step.

    Attributes:
        time: ``(T,)`` seconds at every substep (``T = duration / dt + 1``).
        p, theta, downtrack: ``(K, T)`` crosstrack (m), heading (degrees) and downtrack (m).
        control_time: ``(C,)`` seconds of the control steps.
        p_true, theta_true: ``(K, C)`` the state the controller observed at each control step.
        p_hat, theta_hat: ``(K, C)`` the controller's predictions from the observation.
        phi: ``(K, C)`` steering applied (degrees).
    """

    time: Array
    p: Array
    theta: Array
    downtrack: Array
    control_time: Array
    p_true: Array
    theta_true: Array
    p_hat: Array
    theta_hat: Array
    phi: Array


def simulate(
    controller: Network,
    observe: Observe,
    p0,
    theta0=0.0,
    downtrack0=322.0,
    *,
    duration: float = 25.0,
    control_period: float = 1.0,
    coeffs: tuple[float, float] = PAPER_COEFFS,
) -> Trajectories:
    """Closed-loop trajectories from K starts.

    Arguments:
        controller: image (128 pixels, row-major 8×16, [0, 1]) -> (p̂ m, θ̂ deg).
        observe: ``(states (K, 3) rows (p, θ, downtrack), step) -> images (K, 8, 16) or (K, 128)``.
        p0, theta0, downtrack0: starts, broadcast to (K,) (m, degrees, m).
        duration: seconds simulated; control_period: seconds between observations (a multiple of dt = 0.05 s).
        coeffs: the steering law's (c1, c2).

    Returns:
        `Trajectories`; the dynamics are `verigan.reach.dynamics.substep`, the same the reachability uses.
    """
    p, theta, down = (np.array(a, dtype=np.float64) for a in np.broadcast_arrays(p0, theta0, downtrack0))
    p, theta, down = p.reshape(-1), theta.reshape(-1), down.reshape(-1)
    substeps = round(control_period / dynamics.DT)
    if substeps < 1 or abs(substeps * dynamics.DT - control_period) > 1e-9:
        raise InputError(f"`control_period` {control_period} s must be a positive multiple of {dynamics.DT} s")
    controls = round(duration / control_period)
    if controls < 1 or abs(controls * control_period - duration) > 1e-9:
        raise InputError(f"`duration` {duration} s must be a positive multiple of the control period")
    if controller.n_outputs != 2:
        raise InputError(f"the controller has {controller.n_outputs} outputs, expected 2 (p̂, θ̂)")
    k, steps = p.size, controls * substeps
    out_p, out_theta, out_down = (np.empty((k, steps + 1)) for _ in range(3))
    rec = {name: np.empty((k, controls)) for name in ("p_true", "theta_true", "p_hat", "theta_hat", "phi")}
    out_p[:, 0], out_theta[:, 0], out_down[:, 0] = p, theta, down
    for c in range(controls):
        images = np.asarray(observe(np.stack([p, theta, down], axis=1), c), dtype=np.float64).reshape(k, -1)
        if images.shape[1] != controller.n_inputs:
            raise InputError(f"observations have {images.shape[1]} pixels, the controller takes {controller.n_inputs}")
        pred = controller.evaluate(images)
        phi = coeffs[0] * pred[:, 0] + coeffs[1] * pred[:, 1]
        for name, value in (
            ("p_true", p),
            ("theta_true", theta),
            ("p_hat", pred[:, 0]),
            ("theta_hat", pred[:, 1]),
        ):
            rec[name][:, c] = value
        rec["phi"][:, c] = phi
        for j in range(substeps):
            down = down + dynamics.SPEED * dynamics.DT * np.cos(np.deg2rad(theta))
            p, theta = dynamics.substep(p, theta, phi)
            i = c * substeps + j + 1
            out_p[:, i], out_theta[:, i], out_down[:, i] = p, theta, down
    return Trajectories(
        time=np.arange(steps + 1, dtype=np.float64) * dynamics.DT,
        p=out_p,
        theta=out_theta,
        downtrack=out_down,
        control_time=np.arange(controls, dtype=np.float64) * control_period,
        **rec,
    )


def rendered_observer(seed: int) -> Observe:
    """Observations from the runway renderer, with nuisance variation from ``np.random.default_rng(seed)``."""
    from verigan.observations.render import prepare, render

    rng = np.random.default_rng(seed)
    scene = prepare()  # once, not per step: the scene's precomputation costs more than a step's render

    def observe(states: Array, step: int) -> np.ndarray:
        del step
        return render(states, seed=rng, params=scene)

    return observe


def generated_observer(generator: Network, *, latent_bound: float, seed: int) -> Observe:
    """Observations ``G(z, p, θ)`` with a fresh ``z ~ U[−latent_bound, latent_bound]^n`` per start and step.

    ``generator`` takes (z, p m, θ deg) and gives images in the controller's [0, 1] convention (map a [−1, 1]
    generator with ``Network.then_affine`` first).
    """
    n_latent = generator.n_inputs - 2
    if n_latent < 1:
        raise InputError(f"the generator takes {generator.n_inputs} inputs; expected latent z then (p, θ)")
    if not latent_bound > 0:
        raise InputError(f"`latent_bound` must be positive, got {latent_bound!r}")
    rng = np.random.default_rng(seed)

    def observe(states: Array, step: int) -> np.ndarray:
        del step
        z = rng.uniform(-latent_bound, latent_bound, (len(states), n_latent))
        return generator.evaluate(np.concatenate([z, states[:, :2]], axis=1))

    return observe
