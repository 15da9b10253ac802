"""Compose a generator and a controller (and a linear control law) into one ReLU network.

The paper verifies the closed loop on one network from (latent z, state s) to the steering command:
``φ = c · controller(image_scale * G(z, s) + image_shift)``. `compose` builds it with adjacent affine layers
fused (G's last layer merged with the controller's first, as the published ``full_mlp_*.nnet`` files were
made), so the verifier sees one plain stack of affine layers with ReLU between.

A controller's domain (an NNet clip, e.g. [0, 1] for images) is not affine. It is kept EXACT with one extra
ReLU layer (`clip_layer`): ``clip(x, lo, hi) = lo + relu(x - lo) - relu(x - hi)``, so the composition is the
true function of the controller as read, not only its restriction to the domain.
"""

from __future__ import annotations

import numpy as np

from verigan._errors import InputError
from verigan._typing import Array
from verigan.networks.network import Network

CLIP_PASSTHROUGH_ABOVE = 2.0**20
"""Bounds larger than this in magnitude use the pass-through form of the clip (see `clip_layer`)."""


def clip_layer(lower, upper) -> tuple[Array, Array, Array, Array]:
    """``clip(x, lower, upper) = R @ relu(P @ x + q) + t`` exactly, for every ``x``.

    Arguments:
        lower, upper: ``(n,)`` bounds, ``-inf``/``+inf`` allowed (no bound on that side).

    Returns:
        ``P`` ``(m, n)``, ``q`` ``(m,)``, ``R`` ``(n, m)``, ``t`` ``(n,)`` with ``m <= 4n``. Per input:
        both bounds finite: ``lo + relu(x - lo) - relu(x - hi)`` (2 units); only ``hi``:
        ``hi - relu(hi - x)``; only ``lo``: ``lo + relu(x - lo)`` (1 unit); neither:
        ``relu(x) - relu(-x)`` (2 units). A bound beyond ±`CLIP_PASSTHROUGH_ABOVE` would swamp ``x`` in
        ``x - lo``, so such inputs pass ``x`` through as ``relu(x) - relu(-x)`` and add ``relu(lo - x)``
        and ``-relu(x - hi)`` for their finite bounds (up to 4 units): exact, and no precision lost.
        Bounds at ±float64 max (what `save_nnet` writes for "no domain") count as infinite: no finite
        float64 lies beyond them, so clipping there is the identity.
    """
    lower, upper = _no_sentinels(lower, upper)
    n = lower.size
    rows_p, rows_q, cols_r = [], [], []  # unit j: relu(P_j x + q_j), contributing R[:, j]
    t = np.zeros(n)

    def unit(i, sign_x, q, out_sign):
        p = np.zeros(n)
        p[i] = sign_x
        r = np.zeros(n)
        r[i] = out_sign
        rows_p.append(p)
        rows_q.append(q)
        cols_r.append(r)

    for i in range(n):
        lo, hi = lower[i], upper[i]
        big = max(abs(lo) if np.isfinite(lo) else 0.0, abs(hi) if np.isfinite(hi) else 0.0)
        if np.isfinite(lo) and np.isfinite(hi) and big <= CLIP_PASSTHROUGH_ABOVE:
            unit(i, 1.0, -lo, 1.0)
            unit(i, 1.0, -hi, -1.0)
            t[i] = lo
        elif np.isfinite(hi) and not np.isfinite(lo) and big <= CLIP_PASSTHROUGH_ABOVE:
            unit(i, -1.0, hi, -1.0)
            t[i] = hi
        elif np.isfinite(lo) and not np.isfinite(hi) and big <= CLIP_PASSTHROUGH_ABOVE:
            unit(i, 1.0, -lo, 1.0)
            t[i] = lo
        else:
            unit(i, 1.0, 0.0, 1.0)
            unit(i, -1.0, 0.0, -1.0)
            if np.isfinite(lo):
                unit(i, -1.0, lo, 1.0)  # + relu(lo - x)
            if np.isfinite(hi):
                unit(i, 1.0, -hi, -1.0)  # - relu(x - hi)
    return np.array(rows_p), np.array(rows_q), np.array(cols_r).T, t


def _no_sentinels(lower, upper) -> tuple[Array, Array]:
    """Bounds at ±float64 max (the NNet "no domain" value) as ±inf: clipping there is the identity."""
    big = np.finfo(np.float64).max
    lower = np.asarray(lower, dtype=np.float64).reshape(-1).copy()
    upper = np.asarray(upper, dtype=np.float64).reshape(-1).copy()
    lower[lower <= -big] = -np.inf
    upper[upper >= big] = np.inf
    return lower, upper


def clipping_domain(network: Network) -> tuple[Array, Array] | None:
    """The network's domain if it clips any finite float64 input, else None (no clip layer needed)."""
    if network.domain is None:
        return None
    lower, upper = _no_sentinels(*network.domain)
    if not (np.isfinite(lower).any() or np.isfinite(upper).any()):
        return None
    return lower, upper


def _diag_affine(scale, shift, n: int, what: str) -> tuple[Array, Array]:
    try:
        s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (n,)).copy()
        c = np.broadcast_to(np.asarray(shift, dtype=np.float64), (n,)).copy()
    except ValueError:
        raise InputError(f"image_scale and image_shift must be scalars or have {n} entries ({what})") from None
    if not (np.isfinite(s).all() and np.isfinite(c).all()):
        raise InputError("image_scale and image_shift must be finite")
    return s, c


def compose(
    generator: Network,
    controller: Network,
    control_law=None,
    *,
    image_scale=1.0,
    image_shift=0.0,
    names: tuple[str, str] = ("generator", "controller"),
) -> Network:
    """One network from the generator's input (z, s) to the controller's output, or to the control.

    Arguments:
        generator: ``G``, inputs ``(z, s)`` (with its own domain and input transform, which the result keeps),
            outputs an image ``x`` of ``n`` pixels.
        controller: takes ``image_scale * x + image_shift`` (``n`` inputs); its domain, if any, is clipped
            exactly (module docstring).
        control_law: optional coefficients ``c``, shape ``(n_ctrl_out,)`` (one output ``c · y``, e.g. the
            steering ``φ = -0.74 p̂ - 0.44 θ̂`` with ``c = (-0.74, -0.44)``, degrees) or ``(m, n_ctrl_out)``;
            folded into the last layer.
        image_scale, image_shift: scalars or ``(n,)``. Convention of the published networks: the
            supervised MLP generator outputs images in [-1, 1] (tanh-like; its last layer is linear and we
            measured [-1.14, 1.05] on the training box) while TinyTaxiNet takes [0, 1] images, so compose
            them with ``image_scale=0.5, image_shift=0.5`` (``(g + 1) / 2``). That reproduces
            ``full_mlp_supervised.nnet`` (max error 6e-6 on 10,000 inputs; all three read with normalisation
            ignored, the generators with `PUBLISHED_INPUT_SCALE`).
        names: how the two networks are named in error messages (e.g. their files).

    Returns:
        The composed network: the generator's domain and input transform, identity output transform, layers
        ``G_1 .. G_{k-1}``, the fused ``(controller_1 ∘ affine ∘ G_k)`` (or, with a controller domain, the
        clip's first layer fused with ``G_k`` and its second with ``controller_1``), then the rest of the
        controller, with its output transform and the control law folded into the last layer.
    """
    g_name, c_name = names
    if generator.n_outputs != controller.n_inputs:
        raise InputError(f"{g_name} has {generator.n_outputs} outputs, but {c_name} takes {controller.n_inputs} inputs")
    n = generator.n_outputs
    scale, shift = _diag_affine(image_scale, image_shift, n, f"{g_name} has {n} outputs")
    # The generator's last layer, followed by its output transform and the image transform: x = W h + b.
    gw = generator.weights[-1] * (generator.output_scale * scale)[:, None]
    gb = (generator.biases[-1] * generator.output_scale + generator.output_offset) * scale + shift
    # The controller's first layer with its input transform folded in: W1 (x - off) / s + b1.
    c = controller.fused()
    cw, cb = c.weights[0], c.biases[0]
    weights = list(generator.weights[:-1])
    biases = list(generator.biases[:-1])
    domain = clipping_domain(controller)
    if domain is None:
        weights.append(cw @ gw)
        biases.append(cw @ gb + cb)
    else:
        p, q, r, t = clip_layer(*domain)
        weights += [p @ gw, cw @ r]
        biases += [p @ gb + q, cw @ t + cb]
    weights += list(c.weights[1:])
    biases += list(c.biases[1:])
    if control_law is not None:
        law = np.atleast_2d(np.asarray(control_law, dtype=np.float64))
        if law.ndim != 2 or law.shape[1] != controller.n_outputs:
            raise InputError(
                f"control law has {law.shape[-1]} coefficients per output, but {c_name} has "
                f"{controller.n_outputs} outputs"
            )
        if not np.isfinite(law).all():
            raise InputError("control law coefficients must be finite")
        weights[-1], biases[-1] = law @ weights[-1], law @ biases[-1]
    return Network(
        tuple(weights),
        tuple(biases),
        input_offset=generator.input_offset,
        input_scale=generator.input_scale,
        domain=generator.domain,
    )
