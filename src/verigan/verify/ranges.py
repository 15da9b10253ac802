"""Certified ranges of a network's outputs over a VNN-LIB property's input set (``verigan verify --bounds``).

For every output ``Y_j`` and every distinct linear form ``a . Y`` of the property's constraints: a certified
minimum and maximum over the union of the property's boxes (each widened by an ulp, as the proof's), by
`verigan.optimize.bab.maximize`, with the values attained (the gap says how tight each bound is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verigan._errors import InputError
from verigan.networks.network import Network
from verigan.optimize.bab import maximize
from verigan.verify.search import proof_box
from verigan.verify.vnnlib import Property


@dataclass(frozen=True)
class Range:
    """``certified_min <= attained_min`` and ``attained_max <= certified_max``; the attained values are the
    network's at some input of the set; ``converged``: both gaps within the tolerance."""

    name: str
    form: np.ndarray
    certified_min: float
    attained_min: float
    attained_max: float
    certified_max: float
    converged: bool


def _name(a: np.ndarray) -> str:
    return " ".join(f"{v:+g}*Y_{j}" for j, v in enumerate(a) if v != 0)


def output_ranges(network: Network, prop: Property, *, max_splits: int = 1000, tol: float = 1e-4) -> list[Range]:
    """The certified ranges of every output and every constraint's linear form (see the module docstring)."""
    m = network.n_outputs
    if prop.n_inputs != network.n_inputs or prop.n_outputs != m:
        raise InputError(
            f"{prop.path}: declares {prop.n_inputs} inputs and {prop.n_outputs} outputs, the network has "
            f"{network.n_inputs} and {m}"
        )
    forms = [np.eye(m)[j] for j in range(m)]
    names = [f"Y_{j}" for j in range(m)]
    for case in prop.cases:
        for d in case.disjuncts:
            for a in d.A:
                if not any(np.array_equal(a, f) for f in forms):
                    forms.append(a.copy())
                    names.append(_name(a))
    boxes = [proof_box(c.lower, c.upper) for c in prop.cases]
    lo = np.array([b[0] for b in boxes for _ in forms for _ in (0, 1)])
    hi = np.array([b[1] for b in boxes for _ in forms for _ in (0, 1)])
    c = np.array([s * f for _ in boxes for f in forms for s in (-1.0, 1.0)])
    r = maximize(network, lo, hi, c, tol=tol, max_splits=max_splits)
    shape = (len(boxes), len(forms), 2)
    bound, value, conv = r.bound.reshape(shape), r.value.reshape(shape), r.converged.reshape(shape)
    return [
        Range(
            names[j],
            forms[j],
            float(-bound[:, j, 0].max()),
            float(-value[:, j, 0].max()),
            float(value[:, j, 1].max()),
            float(bound[:, j, 1].max()),
            bool(conv[:, j].all()),
        )
        for j in range(len(forms))
    ]
