"""Taxi dynamics and the paper's over-approximated successor box of a cell.

The aircraft taxis at v = 5 m/s with wheelbase L = 5 m. One control step lasts 1 s: the steering angle φ
(degrees) is held for 20 Euler substeps of dt = 0.05 s, each

    p ← p + v·dt·sin θ,    θ ← θ + rad2deg((v/L)·dt·tan φ)    (θ, φ in degrees; p in metres),

both right-hand sides evaluated at the old state (as the paper's ``next_state``).

Why the corner rule is sound. Write one substep as (p, θ) ↦ (p + a·sin θ, θ + b(φ)) with a = v·dt > 0 and b(φ)
= rad2deg((v/L)·dt·tan φ). While |φ| < 90°, b is increasing in φ. The heading after k substeps is θ_k = θ_0 +
Σ_{j<k} b(φ_j): increasing in θ_0 and in every φ_j, and independent of p. The crosstrack error is p_k = p_0 +
a·Σ_{j<k} sin θ_j: increasing in p_0 and, while every θ_j stays in (−90°, 90°) where sin is increasing,
increasing in θ_0 and every φ_j. Hence for any start (p_0, θ_0) in a cell [p_min, p_max] × [θ_min, θ_max] and
any steering sequence φ_j ∈ [φ_min, φ_max] (held, or even changing between substeps) the state after 20
substeps lies between the trajectory of the lower corner under φ_min and that of the upper corner under φ_max
— *provided* the two corner trajectories keep |θ| < 90° (every heading lies between them, by the same
monotonicity) and |φ_min|, |φ_max| < 90°. `successor_boxes` checks exactly these conditions and refuses
otherwise.

In float64 the same holds for the computed maps: rounding to nearest is monotone, so each floating-point
operation (+, × by a positive constant, deg2rad, rad2deg) preserves order, and so do sin and tan as
implemented (faithfully rounded, monotone in practice on these ranges); a state simulated with `control_step`
therefore lands inside the box computed by the same operations. Against exact real arithmetic the corners may
be off by a few tens of ulps (~1e-14 m or degrees); ``margin`` widens the box outward by that much or more if
wanted (0 reproduces the paper).
"""

from __future__ import annotations

import numpy as np

from verigan._errors import ProblemError
from verigan._typing import Array, BoolArray

PAPER_COEFFS = (-0.74, -0.44)
"""The paper's steering law φ = −0.74 p̂ − 0.44 θ̂ (degrees) from the controller's outputs (p̂, θ̂): the default
of every command and problem that takes one."""
SPEED = 5.0
"""v, m/s."""
WHEELBASE = 5.0
"""L, m."""
DT = 0.05
"""Substep, s."""
SUBSTEPS = 20
"""Substeps per control step (1 s)."""


def substep(p: Array, theta: Array, phi: Array) -> tuple[Array, Array]:
    """One Euler substep of dt = 0.05 s: p in m, θ and φ in degrees (broadcast); returns (p, θ)."""
    return _substep(p, theta, heading_increment(phi))


def heading_increment(phi: Array) -> Array:
    """The heading change of one substep under steering φ (degrees): rad2deg((v/L)·dt·tan φ)."""
    return np.rad2deg(SPEED / WHEELBASE * DT * np.tan(np.deg2rad(phi)))


def _substep(p: Array, theta: Array, increment: Array) -> tuple[Array, Array]:
    return p + SPEED * DT * np.sin(np.deg2rad(theta)), theta + increment


def control_step(p: Array, theta: Array, phi: Array) -> tuple[Array, Array]:
    """One control step (1 s = 20 substeps) with steering φ (degrees) held; returns (p m, θ deg).

    φ is held, so its heading increment is computed once (the same operations as `substep`, bit for bit)."""
    increment = heading_increment(phi)
    for _ in range(SUBSTEPS):
        p, theta = _substep(p, theta, increment)
    return p, theta


def successor_boxes(
    lower: Array, upper: Array, phi_min: Array, phi_max: Array, *, margin: float = 0.0
) -> tuple[Array, Array]:
    """The paper's successor box of each cell: lower corner under φ_min, upper corner under φ_max.

    Arguments:
        lower, upper: (C, 2) cells (p m, θ deg).
        phi_min, phi_max: (C,) steering bounds, degrees; non-finite marks an unknown cell (its box is NaN).
        margin: widen every finite box outward by this much (m in p, degrees in θ); 0 is the paper's rule.

    Returns:
        next_lower, next_upper: (C, 2) boxes containing every state one control step later (module docstring).

    Raises:
        ProblemError: some known cell has |φ| ≥ 90° or a corner heading leaves (−90°, 90°) during the step,
            where the corner rule would not be sound.
    """
    known = np.isfinite(phi_min) & np.isfinite(phi_max)
    next_lower = np.full(lower.shape, np.nan)
    next_upper = np.full(upper.shape, np.nan)
    idx = np.flatnonzero(known)
    bad_phi = (np.abs(phi_min[idx]) >= 90.0) | (np.abs(phi_max[idx]) >= 90.0)
    if bad_phi.any():
        k = idx[np.flatnonzero(bad_phi)[0]]
        raise ProblemError(
            f"{int(bad_phi.sum())} cell(s) have steering bounds outside (-90°, 90°), e.g. the cell "
            f"{_cell(lower[k], upper[k])} with φ ∈ [{phi_min[k]:g}, {phi_max[k]:g}]°: "
            "the successor box rule needs tan φ increasing"
        )
    (p_lo, t_lo), (p_hi, t_hi), worst = corner_step(lower[idx], upper[idx], phi_min[idx], phi_max[idx])
    bad_theta = ~(worst < 90.0)
    if bad_theta.any():
        k = idx[np.flatnonzero(bad_theta)[0]]
        raise ProblemError(
            f"{int(bad_theta.sum())} cell(s) reach headings |θ| ≥ 90° within one control step, "
            f"e.g. the cell {_cell(lower[k], upper[k])} with φ ∈ [{phi_min[k]:g}, {phi_max[k]:g}]°: "
            "the successor box rule needs sin θ increasing along the way",
            hint="restrict the grid's θ range or tighten the control bounds",
        )
    next_lower[idx, 0], next_lower[idx, 1] = p_lo - margin, t_lo - margin
    next_upper[idx, 0], next_upper[idx, 1] = p_hi + margin, t_hi + margin
    return next_lower, next_upper


def corner_rule_applies(lower: Array, upper: Array, phi_min: Array, phi_max: Array) -> BoolArray:
    """(C,) the cells with control bounds on which `successor_boxes` is sound: |φ| < 90° and both corner
    headings within (−90°, 90°) for the whole step (the checks `successor_boxes` refuses on), cell by cell."""
    known = np.isfinite(phi_min) & np.isfinite(phi_max)
    ok = known & (np.abs(phi_min) < 90.0) & (np.abs(phi_max) < 90.0)
    idx = np.flatnonzero(ok)
    ok[idx] = corner_step(lower[idx], upper[idx], phi_min[idx], phi_max[idx])[2] < 90.0
    return ok


def corner_step(lower: Array, upper: Array, phi_min: Array, phi_max: Array) -> tuple[tuple, tuple, Array]:
    """One control step of the corner rule on boxes ``(K, 2)``: the lower corner under φ_min and the upper
    under φ_max for `SUBSTEPS` substeps; returns ``((p_lo, θ_lo), (p_hi, θ_hi), worst)``, ``worst`` the largest
    corner |θ| along the way (the rule is sound only while it stays below 90°, and |φ| < 90°)."""
    p_lo, t_lo = lower[:, 0], lower[:, 1]
    p_hi, t_hi = upper[:, 0], upper[:, 1]
    inc_lo, inc_hi = heading_increment(phi_min), heading_increment(phi_max)
    worst = np.maximum(np.abs(t_lo), np.abs(t_hi))
    for _ in range(SUBSTEPS):
        p_lo, t_lo = _substep(p_lo, t_lo, inc_lo)
        p_hi, t_hi = _substep(p_hi, t_hi, inc_hi)
        worst = np.maximum(worst, np.maximum(np.abs(t_lo), np.abs(t_hi)))
    return (p_lo, t_lo), (p_hi, t_hi), worst


def _cell(lower: Array, upper: Array) -> str:
    return f"p ∈ [{lower[0]:g}, {upper[0]:g}] m, θ ∈ [{lower[1]:g}, {upper[1]:g}]°"
