"""The network type: an immutable feed-forward stack of affine layers with ReLU between them.

A `Network` maps a physical input ``x`` (shape ``(..., n_in)``) to a physical output:

    x  ->  clip(x, domain)  ->  u = (x - input_offset) / input_scale
       ->  h = W_k relu(... relu(W_1 u + b_1) ...) + b_k
       ->  y = h * output_scale + output_offset

ReLU follows every layer but the last. The input and output transforms are diagonal affine maps kept apart
from the layers so that file formats with normalisation (NNet) round-trip exactly; `fused` folds them into
the first and last layer for the verifier. The clip to ``domain`` is not affine: verification intersects the
input box with the domain instead (`restrict_box`), after which the clip is the identity on the box.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verigan._errors import InputError, ProblemError
from verigan._typing import Array


def _frozen(a, dtype=np.float64) -> Array:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Network:
    """An immutable ReLU network with explicit diagonal input and output transforms.

    Arguments:
        weights: one matrix per layer, shape ``(n_out, n_in)``.
        biases: one vector per layer, shape ``(n_out,)``.
        input_offset, input_scale: ``u = (x - input_offset) / input_scale``, shape ``(n_in,)``.
        output_offset, output_scale: ``y = h * output_scale + output_offset``, shape ``(n_out,)``.
        domain: optional ``(lower, upper)`` box in physical input units to which inputs are clipped.
    """

    weights: tuple[Array, ...]
    biases: tuple[Array, ...]
    input_offset: Array = field(default=None)  # type: ignore[arg-type]  # set in __post_init__
    input_scale: Array = field(default=None)  # type: ignore[arg-type]  # set in __post_init__
    output_offset: Array = field(default=None)  # type: ignore[arg-type]  # set in __post_init__
    output_scale: Array = field(default=None)  # type: ignore[arg-type]  # set in __post_init__
    domain: tuple[Array, Array] | None = None

    def __post_init__(self):
        ws = tuple(_frozen(w) for w in self.weights)
        bs = tuple(_frozen(b) for b in self.biases)
        if not ws or len(ws) != len(bs):
            raise InputError(f"a network needs one bias per weight matrix (got {len(ws)} and {len(bs)})")
        for k, (w, b) in enumerate(zip(ws, bs, strict=True), start=1):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise InputError(f"layer {k}: weight shape {w.shape} and bias shape {b.shape} do not match")
            if k > 1 and w.shape[1] != ws[k - 2].shape[0]:
                raise InputError(
                    f"layer {k}: takes {w.shape[1]} inputs, but layer {k - 1} has {ws[k - 2].shape[0]} outputs"
                )
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise InputError(f"layer {k}: weights or biases are NaN or infinite")
        n_in, n_out = ws[0].shape[1], ws[-1].shape[0]
        object.__setattr__(self, "weights", ws)
        object.__setattr__(self, "biases", bs)
        for name, n, default in (
            ("input_offset", n_in, 0.0),
            ("input_scale", n_in, 1.0),
            ("output_offset", n_out, 0.0),
            ("output_scale", n_out, 1.0),
        ):
            value = getattr(self, name)
            value = np.full(n, default) if value is None else np.broadcast_to(np.asarray(value, float), (n,))
            if not np.isfinite(value).all():
                raise InputError(f"`{name}` is NaN or infinite")
            if name.endswith("scale") and np.any(value == 0):
                raise InputError(f"`{name}` has a zero entry")
            object.__setattr__(self, name, _frozen(value))
        if self.domain is not None:
            lo, hi = (np.broadcast_to(np.asarray(d, float), (n_in,)) for d in self.domain)
            if np.isnan(lo).any() or np.isnan(hi).any() or np.any(lo > hi):
                raise InputError("`domain` must have lower <= upper in every input")
            object.__setattr__(self, "domain", (_frozen(lo), _frozen(hi)))

    @property
    def n_inputs(self) -> int:
        return self.weights[0].shape[1]

    @property
    def n_outputs(self) -> int:
        return self.weights[-1].shape[0]

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.n_inputs, *(w.shape[0] for w in self.weights))

    @property
    def has_transforms(self) -> bool:
        """Whether the input or output transform is not the identity."""
        return not (
            np.all(self.input_offset == 0)
            and np.all(self.input_scale == 1)
            and np.all(self.output_offset == 0)
            and np.all(self.output_scale == 1)
        )

    def evaluate(self, x, dtype=np.float64) -> np.ndarray:
        """Evaluate on a batch of inputs, shape ``(..., n_in)`` -> ``(..., n_out)``, in ``dtype``."""
        x = np.asarray(x, dtype=dtype)
        if x.shape[-1:] != (self.n_inputs,):
            raise InputError(f"inputs have {x.shape[-1:] or 'no'} columns, the network takes {self.n_inputs}")
        if self.domain is not None:
            big = np.finfo(dtype).max
            lo, hi = (np.clip(d, -big, big).astype(dtype) for d in self.domain)
            x = np.clip(x, lo, hi)
        h = (x - self.input_offset.astype(dtype, copy=False)) / self.input_scale.astype(dtype, copy=False)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.T.astype(dtype, copy=False) + b.astype(dtype, copy=False)
            if k < last:
                h = np.maximum(h, 0)
        return h * self.output_scale.astype(dtype, copy=False) + self.output_offset.astype(dtype, copy=False)

    def fused(self) -> Network:
        """The same function on its domain, with the transforms folded into the first and last layer."""
        ws, bs = list(self.weights), list(self.biases)
        ws[0] = ws[0] / self.input_scale[None, :]
        bs[0] = bs[0] - ws[0] @ self.input_offset
        ws[-1] = ws[-1] * self.output_scale[:, None]
        bs[-1] = bs[-1] * self.output_scale + self.output_offset
        return Network(tuple(ws), tuple(bs), domain=self.domain)

    def with_domain(self, lower, upper) -> Network:
        """A copy with ``domain`` replaced."""
        return Network(
            self.weights,
            self.biases,
            self.input_offset,
            self.input_scale,
            self.output_offset,
            self.output_scale,
            domain=(lower, upper),
        )

    def restrict_box(self, lower, upper) -> tuple[Array, Array]:
        """Intersect input boxes ``(..., n_in)`` with the domain; refuse boxes that lie outside it.

        On the returned box the clip is the identity, so the network there is a plain ReLU network and
        sound bounds of the unclipped layers are sound bounds of the clipped network.
        """
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        if self.domain is None:
            return lower, upper
        lo = np.maximum(lower, self.domain[0])
        hi = np.minimum(upper, self.domain[1])
        if np.any(lo > hi):
            bad = np.argwhere(lo > hi)[0]
            raise ProblemError(
                f"input box lies outside the network's domain in input {int(bad[-1])}: "
                f"box [{float(lower[tuple(bad)])}, {float(upper[tuple(bad)])}], domain "
                f"[{float(self.domain[0][bad[-1]])}, {float(self.domain[1][bad[-1]])}]"
            )
        return lo, hi

    def then_affine(self, matrix, offset=None) -> Network:
        """``x -> matrix @ f(x) + offset``: fold an affine map of the output into the last layer."""
        fused = self.fused()
        m = np.atleast_2d(np.asarray(matrix, dtype=np.float64))
        if m.shape[1] != self.n_outputs:
            raise InputError(f"affine map takes {m.shape[1]} inputs, the network has {self.n_outputs} outputs")
        c = np.zeros(m.shape[0]) if offset is None else np.asarray(offset, dtype=np.float64)
        if not (np.isfinite(m).all() and np.isfinite(c).all()):
            raise InputError(
                "the affine map after the network (a control law's coefficients, or an image scale and shift) "
                "has NaN or infinite entries"
            )
        ws, bs = list(fused.weights), list(fused.biases)
        with np.errstate(over="ignore", invalid="ignore"):
            ws[-1], bs[-1] = m @ ws[-1], m @ bs[-1] + c
        if not (np.isfinite(ws[-1]).all() and np.isfinite(bs[-1]).all()):
            raise InputError("the affine map after the network overflows float64 when folded into its last layer")
        return Network(tuple(ws), tuple(bs), domain=self.domain)
