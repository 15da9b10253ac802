"""`verigan.bounds.linear.objective_upper` box by box, compiled (numba): each sub-box uses only its own neurons.

The batched numpy passes (`propagate_zonotope`, `Enclosure`) run a batch as dense products over the neurons
live in *some* box of it; on branch and bound's small sub-boxes a box has about a third of those, and the many
small numpy calls per bound cost more than their arithmetic. This kernel walks the boxes one at a time. Per
box and layer it gathers the weights between *its* live inputs and *its* candidate outputs (a neuron outside
a box's candidates is dead on it: `objective_upper`'s ``candidates``), and on them runs, in order:

* DeepZ with float32 generators and the rounding radius of `verigan.bounds.zonotope` (the same arithmetic;
  Higham's ``γ`` counts the terms a box actually sums, the dropped ones being exact zeros), with the interval
  pass alongside as there (each pre-activation bound the tighter of the two; on ACAS Xu's small sub-boxes the
  interval pass leaves a fraction of the last layer's neurons unstable);
* CROWN's backward pass with the adaptive lower lines (float64), then, where that bound exceeds ``above``,
  the α-CROWN slope search (projected Adam in float32, as `_Rows.search_slopes`; its result is only a choice
  of slopes, every one sound) and the float64 bound with the slopes found; the better bound is kept;
* the attribution of that bound's relaxation error to the inputs, ReluVal's gradient bound, and the objective
  at the box centre and at the corner that maximises the linear bound (float64, on the box's live neurons:
  the same function there).

The numpy `Enclosure` is the reference these are tested against (`tests/bounds/test_boxwise.py`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from verigan._typing import Array
from verigan.bounds.base import ROUNDING_MARGIN, Layers
from verigan.bounds.zonotope import input_half_widths

_UNIT = float(np.finfo(np.float32).eps) / 2
"""Unit roundoff of the float32 generators."""

_UNIT64 = float(np.finfo(np.float64).eps) / 2
"""Unit roundoff of float64 (the interval pass's sums)."""

_FAST = {"contract"}
"""Fast-math flags of the backward passes: fused multiply-adds (inside the rounding margin, as any order is).
Not ``reassoc``: a reduction vectorised under it peels a different number of terms at each array alignment, so
the last bits of a bound changed from run to run (tests/optimize/test_determinism.py); no assumptions about NaN
or infinity."""


@njit(cache=True)
def _gamma(n, unit):
    """Higham's ``γ`` for ``n`` terms, with two more roundings to spare (as `verigan.bounds.zonotope._gamma`)."""
    k = (n + 2) * unit
    return k / (1 - k)


@njit(cache=True)
def _deepz(b, mid, half, dims, candidates, use_candidates, offsets, wt64, biases, unit, buf, out):
    """DeepZ on box ``b``: fills ``buf`` (per layer: the candidates ``cand[cs[k]:cs[k + 1]]``, the positions
    ``in_pos[ins[k]:ins[k + 1]]`` of its live inputs among the previous layer's candidates, their weights at
    ``ws[k]`` (float64 and float32, ``(inputs, candidates)`` row-major), and per candidate its pre-activation
    bounds and input generators) and the output zonotope ``out``; returns the output's generator count.

    The generators are local arrays, one per layer (sized to the box's rows and candidates): the compiler
    then knows they alias nothing, and vectorises the products."""
    cand, cs, in_pos, ins, w64, ws, pre_l, pre_u, in_gen, centre, error, radius, upper, scratch = buf
    n = mid.shape[1]
    d = dims.size
    n_layers = len(wt64)
    rows = d
    for j in range(n):
        centre[j] = mid[b, j]
        error[j] = 0.0
        radius[j] = half[b, j]
    # the generators before the last ReLU (its slopes ``lam_prev`` scale their columns as they are read)
    g_in = np.zeros((d, n), dtype=np.float32)
    for r in range(d):
        g_in[r, dims[r]] = np.float32(half[b, dims[r]])
    lam_prev = np.ones(max(n, len(upper)), dtype=np.float32)
    # the error rows the last ReLU added have one entry each (``fresh_mu`` at ``fresh_pos``): kept apart from
    # the dense rows ``g_in``, so the product scales one weight row for each instead of a full row product
    n_fresh = 0
    fresh_pos, fresh_mu = np.empty(0, dtype=np.int64), np.empty(0, dtype=np.float32)
    inv = np.empty(max(n, len(upper)), dtype=np.int64)
    c_new, e_new, total = scratch[0], scratch[1], scratch[2]
    # the interval pass alongside (post-activation bounds ``[i_lo, i_hi]`` of the previous layer's candidates):
    # its pre-activation bounds intersect the zonotope's, which on small boxes leaves far fewer neurons unstable
    i_lo, i_hi, i_c, i_r, i_s = scratch[3], scratch[4], scratch[5], scratch[6], scratch[7]
    for j in range(n):
        i_lo[j] = mid[b, j] - half[b, j]
        i_hi[j] = mid[b, j] + half[b, j]
    count, at, n_in, m = 0, 0, 0, n
    for k in range(n_layers):
        w_t, bias = wt64[k], biases[k]
        last = k == n_layers - 1
        # this layer's inputs: the previous layer's live candidates (all inputs for the first layer)
        ins[k] = n_in
        if k == 0:
            for i in range(n):
                in_pos[n_in] = i
                n_in += 1
        else:
            for jj in range(m):
                if upper[jj] > 0:
                    in_pos[n_in] = jj
                    inv[jj] = n_in - ins[k]
                    n_in += 1
        n_live = n_in - ins[k]
        cs[k] = count
        for j in range(w_t.shape[1]):
            if last or not use_candidates or candidates[b, offsets[k] + j]:
                cand[count] = j
                count += 1
        m = count - cs[k]
        ws[k] = at
        w_local = np.empty((n_live, m), dtype=np.float32)
        for i in range(n_live):
            gi = in_pos[ins[k] + i] if k == 0 else cand[cs[k - 1] + in_pos[ins[k] + i]]
            for jj in range(m):
                v = w_t[gi, cand[cs[k] + jj]]
                w64[at + i * m + jj] = v
                w_local[i, jj] = np.float32(v)
        at += n_live * m
        gamma = _gamma(n_live, unit)
        for jj in range(m):
            c_new[jj] = bias[cand[cs[k] + jj]]
            e_new[jj] = 0.0
            i_c[jj] = bias[cand[cs[k] + jj]]
            i_r[jj] = 0.0
            i_s[jj] = abs(bias[cand[cs[k] + jj]])
        for i in range(n_live):
            p = in_pos[ins[k] + i]
            ci, ei = centre[p], error[p] + gamma * radius[p]
            im, ir, ia = (i_lo[p] + i_hi[p]) / 2, (i_hi[p] - i_lo[p]) / 2, abs(i_lo[p]) + abs(i_hi[p])
            row = ws[k] + i * m
            for jj in range(m):
                c_new[jj] += w64[row + jj] * ci
                e_new[jj] += abs(w64[row + jj]) * ei
                i_c[jj] += w64[row + jj] * im
                i_r[jj] += abs(w64[row + jj]) * ir
                i_s[jj] += abs(w64[row + jj]) * ia
        # the dense rows' product by BLAS (any summation order is covered by γ), the fresh rows' one term each
        dense = rows - n_fresh
        a_local = np.empty((dense, n_live), dtype=np.float32)
        for r in range(dense):
            for i in range(n_live):
                p = in_pos[ins[k] + i]
                a_local[r, i] = g_in[r, p] * lam_prev[p]
        g_out = np.empty((rows, m), dtype=np.float32)
        if dense and n_live and m:
            g_out[:dense] = np.dot(a_local, w_local)
        else:
            g_out[:dense] = 0
        for f in range(n_fresh):
            i, v = inv[fresh_pos[f]], fresh_mu[f]
            for jj in range(m):
                g_out[dense + f, jj] = v * w_local[i, jj]
        if last:
            out_centre, out_error, out_gen, out_lo, out_hi = out
            slack64 = _gamma(n_live + 4, _UNIT64)
            for jj in range(m):
                out_centre[jj] = c_new[jj]
                out_error[jj] = e_new[jj]
                i_err = i_r[jj] + slack64 * i_s[jj]
                out_lo[jj], out_hi[jj] = i_c[jj] - i_err, i_c[jj] + i_err
                for r in range(rows):
                    out_gen[r, jj] = g_out[r, jj]
            cs[k + 1] = count
            ins[k + 1] = n_in
            ws[k + 1] = at
            return rows
        # pre-activation bounds: a sum of ``rows`` terms errs by at most γ_rows of the true sum
        grow = 1 + 2 * _gamma(rows, unit)
        for jj in range(m):
            total[jj] = 0
        for r in range(rows):  # summed in float64: well inside the γ allowed for a float32 sum
            for jj in range(m):
                total[jj] += abs(np.float64(g_out[r, jj]))
        n_unstable = 0
        # the interval pass's float64 sums err by at most γ of the magnitudes summed (|mid| + rad <= |lo| + |hi|)
        slack64 = _gamma(n_live + 4, _UNIT64)
        for jj in range(m):
            p = cs[k] + jj
            rad = total[jj] * grow
            lo, hi = c_new[jj] - rad - e_new[jj], c_new[jj] + rad + e_new[jj]
            i_err = i_r[jj] + slack64 * i_s[jj]
            lo, hi = max(lo, i_c[jj] - i_err), min(hi, i_c[jj] + i_err)
            pre_l[p], pre_u[p] = lo, hi
            if lo < 0 and hi > 0:
                n_unstable += 1
        # DeepZ's ReLU with the slope rounded to float32 (see `verigan.bounds.zonotope._relu`); one new
        # generator row per unstable neuron
        g_in = g_out
        fresh_pos, fresh_mu = np.empty(n_unstable, dtype=np.int64), np.empty(n_unstable, dtype=np.float32)
        n_fresh = 0
        for jj in range(m):
            p = cs[k] + jj
            lo, hi = pre_l[p], pre_u[p]
            rad = total[jj] * grow
            for r in range(d):
                in_gen[r, p] = g_out[r, jj]
            unstable = lo < 0 and hi > 0
            lam = hi / (hi - lo) if unstable else (1.0 if lo >= 0 else 0.0)
            lam32 = np.float32(lam)
            lam = np.float64(lam32)
            mu = max(-lam * lo, (1 - lam) * hi) / 2 if unstable else 0.0
            centre[jj] = lam * c_new[jj] + mu
            lam_prev[jj] = lam32
            rad = lam * rad + mu
            error[jj] = lam * e_new[jj] + 2 * unit * rad
            radius[jj] = rad * (1 + 2 * unit)
            upper[jj] = hi
            i_lo[jj], i_hi[jj] = max(lo, 0.0), max(hi, 0.0)
            if unstable:
                fresh_pos[n_fresh], fresh_mu[n_fresh] = jj, np.float32(mu)
                n_fresh += 1
        rows += n_fresh
    return rows


@njit(cache=True, fastmath=_FAST)
def _backward(c, mid, rad, box, s, t, slope, tape, lam_in, cur, nxt):
    """CROWN's recursion on one box: the bound. ``box`` is the box's network as `_deepz` left it, ``(cs,
    in_pos, ins, w, ws, biases, cand, kind)``, ``kind`` per candidate 0 dead, 1 active, 2 unstable; ``s, t``
    are the upper lines, ``slope`` the lower lines' slopes. ``tape`` (per candidate, the coefficient on its
    output) and ``lam_in`` (the map on ``x``) are filled; ``cur``, ``nxt`` scratch."""
    cs, in_pos, ins, w, ws, biases, cand, kind = box
    n_layers = len(biases)
    n = mid.size
    last = n_layers - 1
    m = cs[last + 1] - cs[last]
    width = n if last == 0 else cs[last] - cs[last - 1]
    for jj in range(width):
        cur[jj] = 0
    constant = 0.0
    bias = biases[last]
    for o in range(m):
        constant += c[o] * bias[cand[cs[last] + o]]
    for i in range(ins[last + 1] - ins[last]):
        row = ws[last] + i * m
        acc = 0.0
        for o in range(m):
            acc += c[o] * w[row + o]
        cur[in_pos[ins[last] + i]] = acc
    for k in range(last - 1, -1, -1):
        a, m = cs[k], cs[k + 1] - cs[k]
        bias = biases[k]
        for jj in range(m):
            x = cur[jj]
            tape[a + jj] = x
            q = kind[a + jj]
            if q == 2:
                if x > 0:
                    y = x * s[a + jj]
                    constant += x * t[a + jj]
                else:
                    y = x * slope[a + jj]
            elif q == 1:
                y = x
            else:
                y = 0.0 * x
            cur[jj] = y
            constant += y * bias[cand[a + jj]]
        width_in = n if k == 0 else cs[k] - cs[k - 1]
        for ii in range(width_in):
            nxt[ii] = 0
        for i in range(ins[k + 1] - ins[k]):
            row = ws[k] + i * m
            acc = 0.0
            for jj in range(m):
                acc += cur[jj] * w[row + jj]
            nxt[in_pos[ins[k] + i]] = acc
        cur, nxt = nxt, cur
    bound = constant
    for i in range(n):
        lam_in[i] = cur[i]
        bound += cur[i] * mid[i] + abs(cur[i]) * rad[i]
    return bound


@njit(cache=True, fastmath=_FAST)
def _search(c, mid, rad, box, s, t, slope, steps, rate, scratch, best, best_tape, best_lam, goal):
    """Projected Adam on the unstable neurons' lower slopes from ``slope`` (as `_Rows.search_slopes`, here in
    float64: compiled, it costs no more than float32), stopping early once the bound is at most ``goal`` (the
    box is then pruned: more steps would change nothing). Returns the best bound seen, its slopes (``best``),
    and its backward pass's ``best_tape`` and ``best_lam`` (`_backward`: every slope in [0, 1] is sound)."""
    cs, in_pos, ins, w, ws, biases, cand, kind = box
    n_layers = len(biases)
    last = n_layers - 1
    size = cs[last]
    n = mid.size
    first, second = scratch[0], scratch[1]
    tape, lam_in = np.empty(size), np.empty(n)
    cur, nxt = np.empty(scratch.shape[1]), np.empty(scratch.shape[1])
    for p in range(size):
        first[p] = 0
        second[p] = 0
    best_bound = np.inf
    for step in range(steps + 1):
        bound = _backward(c, mid, rad, box, s, t, slope, tape, lam_in, cur, nxt)
        if step == 0 or bound < best_bound:
            best_bound = bound
            best[:size] = slope[:size]
            best_tape[:size] = tape[:size]
            best_lam[:n] = lam_in[:n]
        if step == steps or best_bound <= goal:
            break
        # d bound / d slopes, from the input side up
        for i in range(n):
            cur[i] = mid[i] + np.sign(lam_in[i]) * rad[i]
        c1 = 1 - 0.9 ** (step + 1)
        c2 = 1 - 0.999 ** (step + 1)
        for k in range(last):
            a, m = cs[k], cs[k + 1] - cs[k]
            bias = biases[k]
            for jj in range(m):
                nxt[jj] = bias[cand[a + jj]]
            for i in range(ins[k + 1] - ins[k]):
                v = cur[in_pos[ins[k] + i]]
                row = ws[k] + i * m
                for jj in range(m):
                    nxt[jj] += v * w[row + jj]
            for jj in range(m):
                p, g = a + jj, nxt[jj]
                if kind[p] == 2:
                    x = tape[p]
                    if x > 0:
                        nxt[jj] = g * s[p] + t[p]
                        gs = 0.0
                    else:
                        nxt[jj] = g * slope[p]
                        gs = g * x
                    f = 0.9 * first[p] + 0.1 * gs
                    v = 0.999 * second[p] + 0.001 * gs * gs
                    first[p], second[p] = f, v
                    y = slope[p] - rate * (f / c1) / (np.sqrt(v / c2) + 1e-12)
                    slope[p] = min(max(y, 0.0), 1.0)
                elif kind[p] == 0:
                    nxt[jj] = 0
            cur, nxt = nxt, cur
    return best_bound


@njit(cache=True, fastmath=_FAST)
def _forward(x, box, c, h, z):
    """``c . f(x)`` on the box's live neurons (float64; ``h``, ``z`` scratch)."""
    cs, in_pos, ins, w, ws, biases, cand, kind = box
    n_layers = len(biases)
    for i in range(x.size):
        h[i] = x[i]
    value = 0.0
    for k in range(n_layers):
        a, m = cs[k], cs[k + 1] - cs[k]
        bias = biases[k]
        for jj in range(m):
            z[jj] = bias[cand[a + jj]]
        for i in range(ins[k + 1] - ins[k]):
            v = h[in_pos[ins[k] + i]]
            row = ws[k] + i * m
            for jj in range(m):
                z[jj] += v * w[row + jj]
        if k == n_layers - 1:
            for o in range(m):
                value += c[o] * z[o]
            return value
        for jj in range(m):
            h[jj] = max(z[jj], 0.0) if kind[a + jj] != 0 else 0.0
    return value


@njit(cache=True)
def _boxes(
    lower,
    upper,
    half,
    c,
    above,
    start,
    use_start,
    candidates,
    use_candidates,
    offsets,
    wt64,
    biases,
    dims,
    steps,
    rate,
    margin,
    want_gradient,
    unit,
):
    """Every box's bounds and scores (see the module docstring and `objective_boxes`)."""
    batch, n = lower.shape
    d = dims.size
    n_layers = len(wt64)
    hidden = offsets[-1]
    n_out = wt64[n_layers - 1].shape[1]
    # outputs
    crown_out = np.zeros(batch)
    zono_out = np.zeros(batch)
    lam_out = np.zeros((batch, n))
    attribution = np.zeros((batch, n))
    slopes = np.zeros((batch, hidden), dtype=np.uint8)
    live = np.zeros((batch, hidden), dtype=np.bool_)
    gradient = np.zeros((batch, n))
    values = np.zeros((batch, 2))
    # per-box buffers
    total_cand = hidden + n_out
    widest = n
    cap = 0
    for k in range(n_layers):
        widest = max(widest, wt64[k].shape[1])
        cap += wt64[k].shape[0] * wt64[k].shape[1]
    cand = np.zeros(total_cand, dtype=np.int64)
    cs = np.zeros(n_layers + 1, dtype=np.int64)
    in_pos = np.zeros(total_cand + n, dtype=np.int64)
    ins = np.zeros(n_layers + 1, dtype=np.int64)
    w64 = np.empty(cap)
    ws = np.zeros(n_layers + 1, dtype=np.int64)
    pre_l, pre_u = np.zeros(total_cand), np.zeros(total_cand)
    in_gen = np.empty((d, total_cand), dtype=np.float32)
    centre, error, radius, upper_prev = np.zeros(widest), np.zeros(widest), np.zeros(widest), np.zeros(widest)
    scratch = np.zeros((8, widest))
    buf = (cand, cs, in_pos, ins, w64, ws, pre_l, pre_u, in_gen, centre, error, radius, upper_prev, scratch)
    out_centre, out_error, out_lo, out_hi = np.zeros(n_out), np.zeros(n_out), np.zeros(n_out), np.zeros(n_out)
    out_gen = np.empty((d + hidden, n_out), dtype=np.float32)
    kind = np.zeros(total_cand, dtype=np.int64)
    s64, t64, a64, tuned = np.zeros(total_cand), np.zeros(total_cand), np.zeros(total_cand), np.zeros(total_cand)
    init, best = np.zeros(total_cand), np.zeros(total_cand)
    tape64, tape_t = np.zeros(total_cand), np.zeros(total_cand)
    lam64, lam_t = np.zeros(n), np.zeros(n)
    span = max(total_cand, widest, n)
    scratch64 = np.zeros((2, span))
    scratch_search = np.zeros((2, span))
    point = np.zeros(n)
    mid = (lower + upper) / 2
    rad = (upper - lower) / 2
    tune = steps > 0 and n_layers > 1
    for b in range(batch):
        rows = _deepz(
            b,
            mid,
            half,
            dims,
            candidates,
            use_candidates,
            offsets,
            wt64,
            biases,
            unit,
            buf,
            (out_centre, out_error, out_gen, out_lo, out_hi),
        )
        size = cs[n_layers - 1]
        # the output zonotope's upper bound of c . y (and its rounding radius)
        cb = c[b]
        zono = 0.0
        for o in range(n_out):
            zono += out_centre[o] * cb[o] + out_error[o] * abs(cb[o])
        for r in range(rows):
            acc = 0.0
            for o in range(n_out):
                acc += np.float64(out_gen[r, o]) * cb[o]
            zono += abs(acc)
        # and the interval pass's (its sum of n_out terms rounded up by γ of their magnitudes)
        box_bound, box_mag = 0.0, 0.0
        for o in range(n_out):
            term = max(cb[o] * out_lo[o], cb[o] * out_hi[o])
            box_bound += term
            box_mag += abs(term)
        zono_out[b] = min(zono, box_bound + _gamma(n_out, _UNIT64) * box_mag)
        for k in range(n_layers - 1):
            for p in range(cs[k], cs[k + 1]):
                lo, hi = pre_l[p], pre_u[p]
                if hi <= 0:
                    kind[p], s64[p], t64[p], a64[p] = 0, 0.0, 0.0, 0.0
                elif lo >= 0:
                    kind[p], s64[p], t64[p], a64[p] = 1, 1.0, 0.0, 1.0
                else:  # unstable: the triangle's upper line, the adaptive lower line
                    kind[p] = 2
                    s64[p] = hi / (hi - lo)
                    t64[p] = -s64[p] * lo
                    a64[p] = 1.0 if hi >= -lo else 0.0
                live[b, offsets[k] + cand[p]] = hi > 0
        mb, rb = mid[b], rad[b]
        box = (cs, in_pos, ins, w64, ws, biases, cand, kind)  # this box's network
        bound = _backward(cb, mb, rb, box, s64, t64, a64, tape64, lam64, scratch64[0], scratch64[1])
        chosen, handed = a64, a64
        lam_out[b] = lam64
        todo = tune and bound > above[b]
        if todo:
            for k in range(n_layers - 1):
                for p in range(cs[k], cs[k + 1]):
                    init[p] = start[b, offsets[k] + cand[p]] / 255 if use_start and kind[p] == 2 else s64[p]
            goal = above[b] - margin * (1 + abs(above[b])) - 1e-12  # bounds at most this are pruned, margin and all
            bound_t = _search(cb, mb, rb, box, s64, t64, init, steps, rate, scratch_search, best, tape_t, lam_t, goal)
            for p in range(size):
                tuned[p] = best[p] if kind[p] == 2 else a64[p]
            handed = tuned
            if bound_t < bound:  # never looser than CROWN's adaptive slopes
                bound = bound_t
                chosen = tuned
                lam_out[b] = lam_t
                tape64[:size] = tape_t[:size]
        for k in range(n_layers - 1):  # the slopes handed to sub-boxes, in 1/255
            for p in range(cs[k], cs[k + 1]):
                slopes[b, offsets[k] + cand[p]] = np.uint8(round(handed[p] * 255))
        crown_out[b] = bound
        if todo or not tune:  # attribution: only boxes that can stay open read it
            for p in range(size):
                if kind[p] != 2:
                    continue
                x, a, lo, hi = tape64[p], chosen[p], pre_l[p], pre_u[p]
                err = max(x, 0.0) * t64[p] - min(x, 0.0) * max((1 - a) * hi, -a * lo)
                share = 0.0
                for r in range(d):
                    share += abs(np.float64(in_gen[r, p]))
                share = max(share, 1e-300)
                for r in range(d):
                    attribution[b, dims[r]] += err * (abs(np.float64(in_gen[r, p])) / share)
        top = min(bound, zono)
        if want_gradient and top + margin * (1 + abs(top)) > above[b]:
            _gradient_bound(cb, n, box, scratch64[0], scratch64[1], gradient[b])
        values[b, 0] = _forward(mb, box, cb, scratch64[0], scratch64[1])
        for i in range(n):
            point[i] = upper[b, i] if lam_out[b, i] >= 0 else lower[b, i]
        values[b, 1] = _forward(point, box, cb, scratch64[0], scratch64[1])
    return crown_out, zono_out, lam_out, attribution, slopes, live, gradient, values


@njit(cache=True, fastmath=_FAST)
def _gradient_bound(c, n, box, cur, nxt, out):
    """ReluVal's interval gradient on one box (as `verigan.bounds.linear.gradient_bound`) into ``out``: a
    ReLU's derivative lies in [0, 1] on its live neurons and is 0 on the dead ones."""
    cs, in_pos, ins, w, ws, _, _, kind = box
    last = len(cs) - 2
    m = cs[last + 1] - cs[last]
    width = n if last == 0 else cs[last] - cs[last - 1]
    for jj in range(width):
        cur[jj] = 0
    for i in range(ins[last + 1] - ins[last]):
        row = ws[last] + i * m
        acc = 0.0
        for o in range(m):
            acc += abs(c[o]) * abs(w[row + o])
        cur[in_pos[ins[last] + i]] = acc
    for k in range(last - 1, -1, -1):
        a, m = cs[k], cs[k + 1] - cs[k]
        for jj in range(m):
            if kind[a + jj] == 0:
                cur[jj] = 0
        width_in = n if k == 0 else cs[k] - cs[k - 1]
        for ii in range(width_in):
            nxt[ii] = 0
        for i in range(ins[k + 1] - ins[k]):
            row = ws[k] + i * m
            acc = 0.0
            for jj in range(m):
                acc += cur[jj] * abs(w[row + jj])
            nxt[in_pos[ins[k] + i]] = acc
        cur, nxt = nxt, cur
    for i in range(n):
        out[i] = cur[i]


def objective_boxes(
    layers: Layers,
    lower: Array,
    upper: Array,
    c: Array,
    alpha_steps: int,
    rate: float,
    above,
    gradient: bool,
    start,
    candidates,
):
    """The kernel on boxes ``(B, n)`` and objectives ``c`` ``(B, m)`` (``above``, ``start``, ``candidates`` as
    `objective_upper`'s, or None): ``(crown (B,), zonotope bound (B,), CROWN's map on x (B, n), attribution
    (B, n), slopes (B, hidden) uint8 in 1/255, live (B, hidden), gradient bound (B, n) or None, values (B, 2)
    at the centre and the linear bound's corner)`` (see `verigan.bounds.linear.ObjectiveBound`); no margin on
    the bounds."""
    batch = lower.shape[0]
    offsets, wt64, biases = layers.packed
    dims = np.arange(lower.shape[1], dtype=np.int64)  # every input has a generator row: per box, not per batch
    crown, zono, lam, attribution, slopes, live, g, values = _boxes(
        np.ascontiguousarray(lower, dtype=np.float64),
        np.ascontiguousarray(upper, dtype=np.float64),
        input_half_widths(lower, upper, np.float32),
        np.ascontiguousarray(c, dtype=np.float64),
        np.full(batch, -np.inf) if above is None else np.ascontiguousarray(above, dtype=np.float64),
        np.zeros((1, 1), dtype=np.uint8) if start is None else np.ascontiguousarray(start, dtype=np.uint8),
        start is not None,
        np.zeros((1, 1), dtype=np.bool_) if candidates is None else np.ascontiguousarray(candidates, dtype=np.bool_),
        candidates is not None,
        offsets,
        wt64,
        biases,
        dims,
        alpha_steps,
        rate,
        ROUNDING_MARGIN,
        gradient,
        _UNIT,
    )
    return crown, zono, lam, attribution, slopes, live, (g if gradient else None), values
