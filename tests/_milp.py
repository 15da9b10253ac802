"""An exact oracle: max of c . f(x) over a box for a small ReLU network, as a MILP solved by HiGHS."""

from __future__ import annotations

import numpy as np
from scipy.optimize import Bounds as LPBounds
from scipy.optimize import LinearConstraint, milp
from scipy.sparse import lil_matrix

from verigan.bounds import Layers
from verigan.bounds.interval import interval_preactivations

SOLVER_TOL = 1e-6
"""How far the true maximum may lie above `milp_maximum` (HiGHS's tolerances; measured below 1e-7)."""


def milp_maximum(network, lower, upper, c) -> float:
    """Exact ``max c . f(x)`` over ``[lower, upper]`` with big-M constraints from interval bounds.

    Returns the network's value at the MILP's optimal point (clipped into the box), not the solver's
    objective: HiGHS meets the constraints only to its tolerance (~1e-7), which can lift its objective above
    every value the network attains (seen: 7e-8). The point's value is attained, so a sound upper bound is
    never below it, and the maximum is at most `SOLVER_TOL` above it.
    """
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
    n_var = cursor + sizes[-1]
    lb = np.full(n_var, -np.inf)
    ub = np.full(n_var, np.inf)
    integrality = np.zeros(n_var)
    lb[:n0], ub[:n0] = lower, upper
    lo_c, hi_c = [], []
    A = lil_matrix((4 * sum(sizes) + sizes[-1], n_var))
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
            A[r, prev] = w[i]
            A[r, z[i]] = -1.0
            lo_c.append(-b[i])
            hi_c.append(-b[i])
            r += 1
        if k < len(sizes) - 1:
            for i in range(m):
                # a >= z ; a <= z - l (1 - d) ; a <= u d
                A[r, a[i]], A[r, z[i]] = 1.0, -1.0
                lo_c.append(0.0)
                hi_c.append(np.inf)
                r += 1
                A[r, a[i]], A[r, z[i]], A[r, d[i]] = 1.0, -1.0, -l[i]
                lo_c.append(-np.inf)
                hi_c.append(-l[i])
                r += 1
                A[r, a[i]], A[r, d[i]] = 1.0, -max(u[i], 0.0)
                lo_c.append(-np.inf)
                hi_c.append(0.0)
                r += 1
            prev = a
    A = A[:r].tocsr()
    cost = np.zeros(n_var)
    cost[y_off:] = -np.asarray(c, float)
    res = milp(
        cost,
        constraints=LinearConstraint(A, lo_c, hi_c),
        integrality=integrality,
        bounds=LPBounds(lb, ub),
        options={"mip_rel_gap": 1e-12, "presolve": True},
    )
    assert res.success, res.message
    x = np.clip(res.x[:n0], lower, upper)
    return float(network.evaluate(x) @ np.asarray(c, float))
