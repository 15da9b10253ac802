"""Hand-made bounds tables for the reach tests: grids, control tables, bounds files in the layout."""

from __future__ import annotations

import numpy as np

from verigan.reach.cells import ControlTable, Grid, Partition


def grid(p=(-11.0, 11.0, 16), theta=(-30.0, 30.0, 16)) -> Grid:
    """A uniform grid from (lo, hi, n) per dimension, edges by np.linspace as ``verigan bounds`` has them."""
    return Grid(np.linspace(p[0], p[1], p[2] + 1), np.linspace(theta[0], theta[1], theta[2] + 1))


def table(g: Grid, phi_min, phi_max) -> ControlTable:
    """A control table on the unrefined partition of ``g``; phi arrays broadcast to (n_p, n_θ)."""
    lo = np.broadcast_to(np.asarray(phi_min, dtype=np.float64), g.shape).ravel().copy()
    hi = np.broadcast_to(np.asarray(phi_max, dtype=np.float64), g.shape).ravel().copy()
    n = g.n_cells
    return ControlTable(Partition.from_grid(g), lo, hi, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool))


def linear_table(g: Grid, widen=1.0) -> ControlTable:
    """Bounds of the law φ = −0.74 p − 0.44 θ over each cell (as for perfect perception), widened."""
    lower, upper = Partition.from_grid(g).lower, Partition.from_grid(g).upper
    a = -0.74 * upper[:, 0] - 0.44 * upper[:, 1]
    b = -0.74 * lower[:, 0] - 0.44 * lower[:, 1]
    return table(g, (a - widen).reshape(g.shape), (b + widen).reshape(g.shape))


def write_bounds(path, g: Grid, phi_min, phi_max, /, **extra):
    """Write a bounds .npz in the layout of ``verigan bounds``; ``extra`` overrides (None drops) or adds."""
    phi_min = np.broadcast_to(np.asarray(phi_min, dtype=np.float64), g.shape)
    phi_max = np.broadcast_to(np.asarray(phi_max, dtype=np.float64), g.shape)
    keys = dict(
        p_edges=g.p_edges,
        theta_edges=g.theta_edges,
        phi_min=phi_min,
        phi_max=phi_max,
        gap_min=np.zeros(g.shape),
        gap_max=np.zeros(g.shape),
        converged=np.ones(g.shape, dtype=bool),
        latent_bound=np.float64(0.8),
    )
    keys.update(extra)
    keys = {k: v for k, v in keys.items() if v is not None}
    np.savez(path, **keys)
    return path
