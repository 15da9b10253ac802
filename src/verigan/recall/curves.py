"""Recall curves: the fraction of images the generator comes within a radius of (the paper's Fig. 6).

A real image counts as recalled at radius ``r_max`` when some latent point in the box generates an image
within ``r_max`` of it (ℓ2, [0, 1] pixels).  With the certified upper bound (a distance attained) the curve is
a sound *lower* estimate of recall; with the certified lower bound it is a sound *upper* estimate, so the true
curve lies between the two.
"""

from __future__ import annotations

import numpy as np

from verigan._errors import InputError
from verigan._typing import Array, IntArray


def recall_curve(distances, radii) -> Array:
    """Fraction of images with distance ≤ r for each radius: ``distances`` (N,), ``radii`` (R,) -> (R,)."""
    d = np.sort(np.asarray(distances, dtype=np.float64).reshape(-1))
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if d.size == 0:
        raise InputError("a recall curve needs at least one distance")
    return np.searchsorted(d, r, side="right") / d.size


def radii(*distances, count: int = 200) -> Array:
    """``count`` radii from 0 to just past the largest of the given distance arrays (a shared x axis)."""
    finite = [np.asarray(d, dtype=np.float64).reshape(-1) for d in distances]
    top = max((float(d.max()) for d in finite if d.size), default=1.0)
    return np.linspace(0.0, top * 1.02 if top > 0 else 1.0, count)


def extremes(distances, k: int = 4) -> tuple[IntArray, IntArray]:
    """Indices of the ``k`` closest and the ``k`` furthest images (by ``distances`` (N,)), closest first."""
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    order = np.argsort(d, kind="stable")
    k = min(k, d.size)
    return order[:k], order[::-1][:k]
