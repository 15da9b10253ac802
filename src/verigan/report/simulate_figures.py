"""Figures of the closed-loop simulations: trajectories on rendered vs generated images, and predictions.

Each function takes `Trajectories` and returns a matplotlib `Figure` (object API, no pyplot state); the caller
saves it. Crosstrack error p (m) is drawn against downtrack (m) with the runway edges |p| = 10 m dashed.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from verigan.simulate.trajectories import Trajectories

RUNWAY_HALF_WIDTH = 10.0


def trajectories(runs: Mapping[str, Trajectories], *, title=None) -> Figure:
    """One panel per run (e.g. "rendered", "generated"): crosstrack against downtrack, one line per start."""
    fig = Figure(figsize=(5 * len(runs), 4), layout="constrained")
    axes = fig.subplots(1, len(runs), squeeze=False, sharey=True)[0]
    for ax, (name, t) in zip(axes, runs.items(), strict=True):
        colours = [f"C{i % 10}" for i in range(len(t.p))]
        for i, colour in enumerate(colours):
            ax.plot(t.downtrack[i], t.p[i], color=colour, lw=1.2)
            ax.plot(t.downtrack[i, 0], t.p[i, 0], "o", color=colour, ms=3)
        for edge in (-RUNWAY_HALF_WIDTH, RUNWAY_HALF_WIDTH):
            ax.axhline(edge, color="k", ls="--", lw=1)
        ax.set_xlabel("downtrack (m)")
        ax.set_title(f"{name} images")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("crosstrack error p (m)")
    top = max(RUNWAY_HALF_WIDTH, max(float(np.abs(t.p).max()) for t in runs.values())) * 1.1
    axes[0].set_ylim(-top, top)
    fig.suptitle(title or "Closed-loop trajectories")
    return fig


def predictions(runs: Mapping[str, Trajectories], *, title=None) -> Figure:
    """The controller's predictions against the truth at every control step, with the line y = x.

    Rows p and θ, one column per run."""
    fig = Figure(figsize=(4 * len(runs), 7), layout="constrained")
    axes = fig.subplots(2, len(runs), squeeze=False)
    for j, (name, t) in enumerate(runs.items()):
        for i, (truth, pred, what) in enumerate(
            ((t.p_true, t.p_hat, "crosstrack p (m)"), (t.theta_true, t.theta_hat, "heading θ (degrees)"))
        ):
            ax = axes[i, j]
            ax.scatter(truth.ravel(), pred.ravel(), s=6, alpha=0.6)
            lo = float(min(truth.min(), pred.min()))
            hi = float(max(truth.max(), pred.max()))
            ax.plot([lo, hi], [lo, hi], "k--", lw=1)
            ax.set_xlabel(f"true {what}")
            ax.set_ylabel(f"predicted {what}")
            ax.set_title(f"{name} images")
            ax.grid(alpha=0.3)
    fig.suptitle(title or "Controller predictions against the truth")
    return fig
