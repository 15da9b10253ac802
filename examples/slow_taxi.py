"""A user dynamics for `verigan run`: the taxi model at 3 m/s instead of 5 m/s (same wheelbase, 1 s steps).

``dynamics = "slow_taxi.py:successor_boxes"`` in a problem file plugs it in. The function gets the cells with
control bounds and returns, per cell, a box containing every state one control step later. The corner rule
below is sound for the same reason as verigan's own (`verigan.reach.dynamics`): with |phi| < 90 degrees and
headings inside (-90, 90) degrees the step is increasing in p, theta and phi.
"""

import numpy as np

SPEED, WHEELBASE, DT, SUBSTEPS = 3.0, 5.0, 0.05, 20


def successor_boxes(state_lower, state_upper, phi_min, phi_max):
    """(C, 2) cells (p m, theta deg) and (C,) steering bounds (deg) -> (C, 2) lower and upper successors."""
    if (np.abs(phi_min) >= 90).any() or (np.abs(phi_max) >= 90).any():
        raise ValueError("steering bounds outside (-90, 90) degrees")
    lo, hi = state_lower.copy(), state_upper.copy()
    for _ in range(SUBSTEPS):
        for box, phi in ((lo, phi_min), (hi, phi_max)):
            p_next = box[:, 0] + SPEED * DT * np.sin(np.deg2rad(box[:, 1]))
            box[:, 1] = box[:, 1] + np.rad2deg(SPEED / WHEELBASE * DT * np.tan(np.deg2rad(phi)))
            box[:, 0] = p_next
        if (np.abs(lo[:, 1]) >= 90).any() or (np.abs(hi[:, 1]) >= 90).any():
            raise ValueError("a corner heading leaves (-90, 90) degrees")
    return lo, hi
