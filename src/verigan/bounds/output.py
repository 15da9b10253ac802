"""The one entry point: sound elementwise output bounds of a network over input boxes, in any domain.

It lives apart from the contract (`verigan.bounds.base`) because its default domain, `Linear`, is an
implementation of that contract: the contract imports none of its implementations.
"""

from __future__ import annotations

from verigan.bounds.base import Bounds, Domain, Layers, check_boxes, widen
from verigan.bounds.linear import Linear
from verigan.networks.network import Network


def output_bounds(network: Network, lower, upper, domain: Domain | None = None) -> Bounds:
    """Sound elementwise bounds of ``network`` over each input box.

    Arguments:
        network: the network (its domain clip is handled by intersecting the boxes with it).
        lower, upper: boxes, shape ``(B, n_in)``, physical input units.
        domain: `Interval()`, `Zonotope()` or `Linear()` (default).

    Returns:
        `Bounds` with ``lower, upper`` of shape ``(B, n_out)``, widened by the rounding margin.
    """
    lower, upper = check_boxes(network, lower, upper)
    domain = Linear() if domain is None else domain
    out = domain.propagate(Layers.of(network), lower, upper)
    return Bounds(*widen(out.lower, out.upper))
