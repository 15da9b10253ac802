"""Figures of the recall results: distance histograms, recall curves, closest and furthest image pairs.

Each function takes result arrays and returns a matplotlib `Figure` (object API, no pyplot state); the caller
saves it. Distances are ℓ2 over the 128 pixels of the [0, 1] image convention.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from verigan._typing import Array
from verigan.recall.distance import Distances

COLOURS = ("#2c7fb8", "#d95f0e", "#31a354", "#756bb1")


def distance_histograms(results: Mapping[str, Distances], *, bins: int = 40, title=None) -> Figure:
    """Overlaid histograms of the certified distances (the attained upper bound) of each generator."""
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.add_subplot()
    top = max(float(r.upper.max()) for r in results.values())
    edges = np.linspace(0.0, top * 1.02 if top > 0 else 1.0, bins + 1)
    for (name, r), colour in zip(results.items(), COLOURS, strict=False):
        # bins as an array of edges is fine at runtime; the stub wants a Sequence[float]
        ax.hist(r.upper, bins=edges, alpha=0.5, color=colour, label=f"{name} (n={r.upper.size})")  # type: ignore[arg-type]
    ax.set_xlabel("distance to the nearest generated image  min_z ‖G(z, s) − o‖₂")
    ax.set_ylabel("images")
    ax.legend()
    ax.set_title(title or "Certified nearest-generated-image distances")
    return fig


def recall_curves(radii: Array, curves: Mapping[str, tuple[Array, Array]], *, title=None) -> Figure:
    """Recall against r_max: per generator the curve of the upper bounds (solid, a sound lower estimate of
    recall) and of the lower bounds (dashed, a sound upper estimate).

    ``curves[name] = (from_upper, from_lower)``, each (R,) over ``radii`` (R,)."""
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.add_subplot()
    for (name, (from_upper, from_lower)), colour in zip(curves.items(), COLOURS, strict=False):
        ax.plot(radii, from_upper, color=colour, label=f"{name}: certified distance (upper bound)")
        ax.plot(radii, from_lower, color=colour, linestyle="--", label=f"{name}: lower bound")
    ax.set_xlabel("r_max")
    ax.set_ylabel("fraction of images within r_max")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(radii[0], radii[-1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(title or "Recall")
    return fig


def image_pairs(real: Array, generated: Array, distances: Array, labels, *, title=None) -> Figure:
    """Real images (top row) above their nearest generated images (bottom row), one column each.

    Arguments: ``real``, ``generated`` (k, 8, 16) in [0, 1]; ``distances`` (k,); ``labels`` k strings (e.g.
    "closest 1").
    """
    k = len(real)
    fig = Figure(figsize=(1.9 * max(k, 1), 2.6), layout="constrained")
    axes = fig.subplots(2, max(k, 1), squeeze=False)
    for j in range(k):
        for row, image in ((0, real[j]), (1, generated[j])):
            ax = axes[row, j]
            ax.imshow(np.clip(image, 0, 1), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
        axes[0, j].set_title(f"{labels[j]}\nd = {distances[j]:.3f}", fontsize="small")
    axes[0, 0].set_ylabel("real")
    axes[1, 0].set_ylabel("generated")
    fig.suptitle(title or "Closest and furthest images")
    return fig
