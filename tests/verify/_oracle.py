"""An exact oracle for VNN-LIB conjunctions on small ReLU networks: the least worst residual, as a MILP (HiGHS).

The construction is `tests._milp.milp_maximum`'s, with the objective ``max_r (A_r . y - b_r)`` as an epigraph
variable: the conjunction ``A y <= b`` holds somewhere in the box exactly when this minimum is <= 0.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import Bounds as LPBounds
from scipy.optimize import LinearConstraint, milp
from scipy.sparse import lil_matrix

from tests._milp import SOLVER_TOL
from verigan.bounds import Layers
from verigan.bounds.interval import interval_preactivations

__all__ = ["SOLVER_TOL", "milp_min_residual"]


def milp_min_residual(network, lower, upper, A, b) -> float:
    """Exact ``min_x max_r (A_r . f(x) - b_r)`` over ``[lower, upper]`` (big-M MILP with an epigraph variable
    ``t``), as the network's value at the optimal point (attained; the minimum is at most `SOLVER_TOL` below)."""
    layers = Layers.of(network)
    lower, upper = network.restrict_box(np.asarray(lower, float), np.asarray(upper, float))
    pre = interval_preactivations(layers, lower[None], upper[None])
    n0 = lower.size
    # variable layout: x, then per hidden layer (z, a, d), then output y
    sizes = [w.shape[0] for w in layers.weights]
    offsets, cursor = [], n0
    for k in range(len(sizes) - 1):
        offsets.append(cursor)
        cursor += 3 * sizes[k]
    y_off = cursor
    n_var = cursor + sizes[-1] + 1  # ..., y, t
    A_out, b_out = np.atleast_2d(np.asarray(A, float)), np.asarray(b, float).reshape(-1)
    lb = np.full(n_var, -np.inf)
    ub = np.full(n_var, np.inf)
    integrality = np.zeros(n_var)
    lb[:n0], ub[:n0] = lower, upper
    lo_c, hi_c = [], []
    M = lil_matrix((4 * sum(sizes) + sizes[-1] + A_out.shape[0], n_var))
    r = 0
    prev = np.arange(n0)
    for k, (w, b) in enumerate(zip(layers.weights, layers.biases, strict=True)):
        m = w.shape[0]
        if k < len(sizes) - 1:
            z = offsets[k] + np.arange(m)
            a = z + m
            d = a + m
            l, u = pre[k][0][0], pre[k][1][0]
            lb[z], ub[z] = l, u
            lb[a], ub[a] = 0.0, np.maximum(u, 0)
            lb[d], ub[d] = 0.0, 1.0
            integrality[d] = 1
        else:
            z = y_off + np.arange(m)
        for i in range(m):
            M[r, prev] = w[i]
            M[r, z[i]] = -1.0
            lo_c.append(-b[i])
            hi_c.append(-b[i])
            r += 1
        if k < len(sizes) - 1:
            for i in range(m):
                # a >= z ; a <= z - l (1 - d) ; a <= u d
                M[r, a[i]], M[r, z[i]] = 1.0, -1.0
                lo_c.append(0.0)
                hi_c.append(np.inf)
                r += 1
                M[r, a[i]], M[r, z[i]], M[r, d[i]] = 1.0, -1.0, -l[i]
                lo_c.append(-np.inf)
                hi_c.append(-l[i])
                r += 1
                M[r, a[i]], M[r, d[i]] = 1.0, -max(u[i], 0.0)
                lo_c.append(-np.inf)
                hi_c.append(0.0)
                r += 1
            prev = a
    t = n_var - 1
    for row, bound in zip(A_out, b_out, strict=True):  # A_r . y - t <= b_r
        M[r, y_off + np.arange(sizes[-1])] = row
        M[r, t] = -1.0
        lo_c.append(-np.inf)
        hi_c.append(bound)
        r += 1
    M = M[:r].tocsr()
    cost = np.zeros(n_var)
    cost[t] = 1.0
    res = milp(
        cost,
        constraints=LinearConstraint(M, lo_c, hi_c),
        integrality=integrality,
        bounds=LPBounds(lb, ub),
        options={"mip_rel_gap": 1e-12, "presolve": True},
    )
    assert res.success, res.message
    x = np.clip(res.x[:n0], lower, upper)
    return float((A_out @ network.evaluate(x) - b_out).max())
