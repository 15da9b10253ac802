"""The simulation stage: closed-loop runs on rendered and on generated images (the paper's Fig. 7)."""

from __future__ import annotations

import numpy as np

from verigan.pipeline.networks import Networks
from verigan.pipeline.problem import Problem

SIM_STARTS_P = (-8.0, -4.0, 0.0, 4.0, 8.0)
"""Closed-loop simulation starts, crosstrack error (m), heading 0°."""
SIM_DURATION = 20.0
"""Seconds simulated."""


def simulations(problem: Problem, nets: Networks) -> dict:
    """Closed-loop runs from `SIM_STARTS_P` on rendered and on generated images (the paper's Fig. 7)."""
    from verigan.simulate.trajectories import generated_observer, rendered_observer, simulate

    s = problem.settings
    generator, controller = nets.generator, nets.controller
    if generator is None or controller is None:
        raise ValueError("the simulations need the problem's own generator and controller")
    coeffs = (problem.coeffs[0], problem.coeffs[1])  # the taxi's steering law
    runs = {}
    for name, observe in (
        ("rendered", rendered_observer(s.seed)),
        ("generated", generated_observer(generator, latent_bound=problem.latent_bound, seed=s.seed)),
    ):
        runs[name] = simulate(controller, observe, np.array(SIM_STARTS_P), 0.0, duration=SIM_DURATION, coeffs=coeffs)
    return runs
