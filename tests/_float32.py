"""A forward error bound for evaluating a `Network` in floating point, for tests that compare float32 outputs.

Two float32 evaluations of one network (onnxruntime's kernels and numpy's, or one CPU's and another's) differ
by the order of their sums, by fused multiply-adds and by blocking, none of which a fixed tolerance can know.
Each of them, though, is within a bound of the exact real-arithmetic value that follows from the arithmetic
alone (Higham, "Accuracy and Stability of Numerical Algorithms", 2nd ed., §3.1 and §3.5): so two
implementations differ by at most the sum of their bounds, on every IEEE-754 machine.
"""

from __future__ import annotations

import numpy as np

from verigan.networks import Network


def unit_roundoff(dtype) -> float:
    """u = 2^-24 for float32, 2^-53 for float64 (round to nearest)."""
    return float(np.finfo(dtype).eps) / 2


def gamma(n: int, u: float) -> float:
    """γ_n = n·u / (1 − n·u): a sum of n rounded operations has relative error at most γ_n (Higham, Lemma 3.1)."""
    assert n * u < 1
    return n * u / (1 - n * u)


def _rounding(a, dtype) -> np.ndarray:
    """|fl(a) − a| elementwise: zero where ``a`` is already representable in ``dtype`` (finite entries only)."""
    a = np.asarray(a, dtype=np.float64)
    finite = np.isfinite(a) & (np.abs(a) <= np.finfo(dtype).max)
    return np.where(finite, np.abs(np.where(finite, a, 0).astype(dtype).astype(np.float64) - np.where(finite, a, 0)), 0)


def evaluation_error_bound(network: Network, x, dtype=np.float32) -> np.ndarray:
    """A bound on |evaluate(x) in ``dtype`` − the exact real value of ``network`` at x|, shape ``(N, n_out)``.

    The bound (a forward error analysis from the arithmetic alone, valid for any order of summation, with
    or without fused multiply-adds, blocking or flushing subnormals to zero):

    * rounding the inputs, the domain, the transforms, the weights and the biases to ``dtype``: their exact
      rounding errors |fl(a) − a| (zero for a network and inputs already in ``dtype``, as after `save_onnx`);
    * the domain clip is exact and 1-Lipschitz; the input transform ``(x − offset) / scale`` is a rounded
      subtraction and a rounded division (γ_2 relative, which also covers a multiplication by a rounded
      reciprocal);
    * each layer ``W h + b`` with n inputs and the error e of h: the computed sum of the n + 1 rounded terms
      is within γ_{n+1}·(|Ŵ|·(|h| + e) + |b̂|) of the exact sum of the rounded operands Ŵ, ĥ, b̂ (Higham,
      (3.5)), which is within |Ŵ|·e + |Ŵ − W|·|h| + |b̂ − b| of W h + b; underflow adds at most (2n + 1)
      times the smallest normal number (2^-126 for float32) per output; ReLU is 1-Lipschitz, so it passes e
      on, and a neuron whose exact input is below −e is off in the computed network too (error 0);
    * the output transform ``h · scale + offset`` is a layer with one input per output;

    where γ_n = n·u / (1 − n·u) and u = 2^-24 for float32 (Higham, Lemma 3.1). |h| is the magnitude of the
    exact intermediate values at ``x``, computed in float64 (whose own rounding, about 10^9 times smaller than
    float32's, is not counted). The bound is per sample and output, so it follows the magnitudes at the
    test inputs rather than a worst case over a box.
    """
    u = unit_roundoff(dtype)
    tiny = float(np.finfo(dtype).tiny)
    x = np.asarray(x, dtype=np.float64)
    # The inputs: rounding, then the (exact, 1-Lipschitz) clip to the rounded domain.
    h, e = x, _rounding(x, dtype) + tiny
    if network.domain is not None:
        lo, hi = network.domain
        h = np.clip(x, lo, hi)
        e = np.maximum(e, np.maximum(_rounding(lo, dtype), _rounding(hi, dtype)))
    # (x − offset) / scale, each operand rounded, two rounded operations.
    off, s = network.input_offset, network.input_scale
    s_hat = s.astype(dtype).astype(np.float64)
    t = h - off
    e_t = e + _rounding(off, dtype)
    e_t = e_t + u * (np.abs(t) + e_t)
    h = t / s
    e = e_t / np.abs(s_hat) + np.abs(t) * np.abs(s - s_hat) / np.abs(s * s_hat)
    e = e + gamma(2, u) * (np.abs(t) + e_t) / np.abs(s_hat) + tiny
    layers = [*zip(network.weights, network.biases, strict=True)]
    layers.append((np.diag(network.output_scale), network.output_offset))
    for k, (w, b) in enumerate(layers):
        n = 1 if k == len(network.weights) else w.shape[1]
        w_hat, b_hat = np.abs(w.astype(dtype).astype(np.float64)), np.abs(b.astype(dtype).astype(np.float64))
        e_operands = e @ w_hat.T + np.abs(h) @ _rounding(w, dtype).T + _rounding(b, dtype)
        e_sum = gamma(n + 1, u) * ((np.abs(h) + e) @ w_hat.T + b_hat) + (2 * n + 1) * tiny
        h, e = h @ w.T + b, e_operands + e_sum
        if k < len(network.weights) - 1:  # a neuron whose exact input is below −e is off in both: no error
            e = np.where(h < -e, 0.0, e)
            h = np.maximum(h, 0)
    return e


def assert_close_to_exact(computed, network: Network, x, dtype=np.float32) -> None:
    """Assert that ``computed`` (an evaluation of ``network`` at ``x`` in ``dtype``) is within the forward error
    bound of the exact value; the exact value is taken as the float64 evaluation, within its own bound."""
    reference = network.evaluate(x)
    tol = evaluation_error_bound(network, x, dtype) + evaluation_error_bound(network, x, np.float64)
    err = np.abs(np.asarray(computed, dtype=np.float64) - reference)
    worst = np.unravel_index(np.argmax(err / tol), err.shape)
    assert np.all(err <= tol), (
        f"{np.dtype(dtype).name} evaluation off by {err[worst]:.3g} at {worst}, beyond the forward error bound "
        f"{tol[worst]:.3g} (output {reference[worst]:.6g})"
    )
