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


def affine_network(latent_weight=1.0):
    """(z1, z2, p, θ) -> φ = −0.74 p − 0.44 θ + w·z1: a one-layer (affine) stand-in for the full network."""
    from verigan.networks import Network

    return Network((np.array([[latent_weight, 0.0, -0.74, -0.44]]),), (np.zeros(1),))


def corner_bounds(network, state_lower, state_upper, search=None, *, latent_bound=0.8, progress=None):
    """Stand-in for `verigan.optimize.control_bounds`: min and max over the 16 corners of the 4-D box.

    Exact for affine networks (the extremes of an affine function over a box lie at corners); records calls.
    """
    from types import SimpleNamespace

    k = state_lower.shape[0]
    corners = np.array(np.meshgrid(*[[0, 1]] * 4, indexing="ij")).reshape(4, -1).T
    lo = np.concatenate([np.full((k, 2), -latent_bound), state_lower], axis=1)
    hi = np.concatenate([np.full((k, 2), latent_bound), state_upper], axis=1)
    x = lo[:, None, :] + corners[None] * (hi - lo)[:, None, :]
    phi = network.evaluate(x.reshape(-1, 4)).reshape(k, -1)
    corner_bounds.calls.append(k)
    return SimpleNamespace(
        phi_min=phi.min(axis=1),
        phi_max=phi.max(axis=1),
        gap_min=np.zeros(k),
        gap_max=np.zeros(k),
        converged=np.ones(k, dtype=bool),
    )


corner_bounds.calls = []


def verified_table(g: Grid, network, latent_bound=0.8) -> ControlTable:
    """A control table whose bounds come from `corner_bounds` on every grid cell."""
    part = Partition.from_grid(g)
    b = corner_bounds(network, part.lower, part.upper, latent_bound=latent_bound)
    n = part.n_cells
    return ControlTable(part, b.phi_min, b.phi_max, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool))
