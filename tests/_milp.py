"""Exact oracles for small ReLU networks over a box, as MILPs solved by HiGHS: the maximum of ``c . f(x)``
(`milp_maximum`) and the least worst residual of a conjunction ``A f(x) <= b`` (`milp_min_residual`), both on
one big-M encoding of the network (`_encode`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds as LPBounds
from scipy.optimize import LinearConstraint, milp
from scipy.sparse import lil_matrix

from verigan.bounds import Layers
from verigan.bounds.interval import interval_preactivations

SOLVER_TOL = 1e-6
"""How far the true optimum may lie beyond the oracles' attained values (HiGHS's tolerances; measured below
1e-7)."""


@dataclass
class _Encoding:
    """The network's constraints ``matrix`` rows ``lo <= . <= hi`` (``rows`` filled so far), the variables'
    bounds and integrality; ``y`` the output variables' indices, the inputs first (``n0`` of them) and any extra
    variables last; ``lower, upper`` the box inside the network's domain."""

    matrix: lil_matrix
    lo: list
    hi: list
    rows: int
    lb: np.ndarray
    ub: np.ndarray
    integrality: np.ndarray
    y: np.ndarray
    n0: int
    lower: np.ndarray
    upper: np.ndarray


def _encode(network, lower, upper, extra_vars: int = 0, extra_rows: int = 0) -> _Encoding:
    """``y = f(x)`` for ``x`` in ``[lower, upper]`` with big-M constraints from interval bounds, with room for
    ``extra_vars`` variables and ``extra_rows`` constraints of the caller's."""
    layers = Layers.of(network)
    lower, upper = network.restrict_box(np.asarray(lower, float), np.asarray(upper, float))
    pre = interval_preactivations(layers, lower[None], upper[None])
    n0 = lower.size
    # variable layout: x, then per hidden layer (z, a, d), then output y, then the extra variables
    sizes = [w.shape[0] for w in layers.weights]
    offsets, cursor = [], n0
    for k in range(len(sizes) - 1):
        offsets.append(cursor)
        cursor += 3 * sizes[k]
    y_off = cursor
    n_var = cursor + sizes[-1] + extra_vars
    lb = np.full(n_var, -np.inf)
    ub = np.full(n_var, np.inf)
    integrality = np.zeros(n_var)
    lb[:n0], ub[:n0] = lower, upper
    lo_c, hi_c = [], []
    A = lil_matrix((4 * sum(sizes) + sizes[-1] + extra_rows, n_var))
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
    y = y_off + np.arange(sizes[-1])
    return _Encoding(A, lo_c, hi_c, r, lb, ub, integrality, y, n0, lower, upper)


def _solve(enc: _Encoding, cost: np.ndarray) -> np.ndarray:
    """Minimise ``cost`` over the encoding; the optimal input, clipped into the box."""
    res = milp(
        cost,
        constraints=LinearConstraint(enc.matrix[: enc.rows].tocsr(), enc.lo, enc.hi),
        integrality=enc.integrality,
        bounds=LPBounds(enc.lb, enc.ub),
        options={"mip_rel_gap": 1e-12, "presolve": True},
    )
    assert res.success, res.message
    return np.clip(res.x[: enc.n0], enc.lower, enc.upper)


def milp_maximum(network, lower, upper, c) -> float:
    """Exact ``max c . f(x)`` over ``[lower, upper]``.

    Returns the network's value at the MILP's optimal point (clipped into the box), not the solver's
    objective: HiGHS meets the constraints only to its tolerance (~1e-7), which can lift its objective above
    every value the network attains (seen: 7e-8). The point's value is attained, so a sound upper bound is
    never below it, and the maximum is at most `SOLVER_TOL` above it.
    """
    enc = _encode(network, lower, upper)
    cost = np.zeros(enc.lb.size)
    cost[enc.y] = -np.asarray(c, float)
    return float(network.evaluate(_solve(enc, cost)) @ np.asarray(c, float))


def milp_min_residual(network, lower, upper, A, b) -> float:
    """Exact ``min_x max_r (A_r . f(x) - b_r)`` over ``[lower, upper]`` (an epigraph variable ``t`` with
    ``A_r . y - t <= b_r``): the conjunction ``A y <= b`` holds somewhere in the box exactly when it is <= 0.
    Returned as the network's value at the optimal point (attained; the minimum is at most `SOLVER_TOL`
    below)."""
    A_out, b_out = np.atleast_2d(np.asarray(A, float)), np.asarray(b, float).reshape(-1)
    enc = _encode(network, lower, upper, extra_vars=1, extra_rows=A_out.shape[0])
    t = enc.lb.size - 1
    for row, bound in zip(A_out, b_out, strict=True):
        enc.matrix[enc.rows, enc.y] = row
        enc.matrix[enc.rows, t] = -1.0
        enc.lo.append(-np.inf)
        enc.hi.append(bound)
        enc.rows += 1
    cost = np.zeros(enc.lb.size)
    cost[t] = 1.0
    return float((A_out @ network.evaluate(_solve(enc, cost)) - b_out).max())
