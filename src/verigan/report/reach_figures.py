"""Figures of the reachability results: the P1 safe-cell map and the P2 reachable sets, as in the paper.

Each function takes result arrays and returns a matplotlib `Figure` (object API, no pyplot state); saving is
the caller's job. Axes: crosstrack error p (m) across, heading error θ (degrees) up; the runway edges |p| = 10
are dashed lines.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from verigan._typing import Array, BoolArray

SAFE = "#2c7fb8"
INCONCLUSIVE = "#f4a259"
OFF_RUNWAY = "#d9d9d9"
REACHED = "#253494"
NOT_REACHED = "#f7f7f7"
RUNWAY_HALF_WIDTH = 10.0


def safe_map(p_edges: Array, theta_edges: Array, safe: BoolArray, off_runway: BoolArray, *, title=None) -> Figure:
    """The P1 map: certified-safe cells, inconclusive cells and off-runway (failure) cells.

    Arguments:
        p_edges, theta_edges: (n_p + 1,), (n_θ + 1,) cell edges in m and degrees.
        safe, off_runway: (n_p, n_θ) bool, indexed [i_p, i_θ].
    """
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    category = np.where(off_runway, 0, np.where(safe, 2, 1))
    cmap = ListedColormap([OFF_RUNWAY, INCONCLUSIVE, SAFE])
    ax.pcolormesh(p_edges, theta_edges, category.T, cmap=cmap, vmin=-0.5, vmax=2.5, shading="flat")
    _runway(ax)
    on = ~off_runway
    share = safe[on].mean() if on.any() else 0.0
    ax.set_title(title or f"P1: {100 * share:.1f}% of on-runway cells certified safe")
    _legend(fig)
    return fig


def reachable_sets(
    p_edges: Array,
    theta_edges: Array,
    reach: BoolArray,
    converged_step: int,
    *,
    steps=(0, 5, 10, 15),
    steps_per_edge: int = 1,
) -> Figure:
    """P2: the reachable sets R_t at the given steps (1 s each) and the converged set, side by side.

    Arguments:
        reach: (T, n_p, n_θ) bool, R_0 … R_{T−1}, entry k at control step ``steps_per_edge · k``.
        converged_step: first entry k with R_{k+1} = R_k, or −1 (the last panel then shows R_{T−1}, not
            converged).
        steps_per_edge: control steps between entries (unrolled edges); steps not on an edge are skipped.
    """
    m = steps_per_edge
    last = reach.shape[0] - 1
    panels = []
    for t in steps:
        if t % m:
            continue
        if t // m <= last:
            panels.append((f"t = {t} s", reach[t // m]))
        elif converged_step >= 0:  # beyond the fixed point every set equals it
            panels.append((f"t = {t} s (fixed point)", reach[last]))
    if converged_step >= 0:
        panels.append((f"converged (t = {m * converged_step} s)", reach[converged_step]))
    else:
        panels.append((f"t = {m * last} s (not converged)", reach[last]))
    fig = Figure(figsize=(3.0 * len(panels), 3.4), layout="constrained")
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    cmap = ListedColormap([NOT_REACHED, REACHED])
    for ax, (label, cells) in zip(axes, panels, strict=True):
        ax.pcolormesh(p_edges, theta_edges, cells.T.astype(int), cmap=cmap, vmin=0, vmax=1, shading="flat")
        _runway(ax, ylabel=ax is axes[0])
        ax.set_title(f"{label}: {int(cells.sum())} cells", fontsize="medium")
    fig.suptitle("P2: reachable sets")
    return fig


def refined_safe_map(lower: Array, upper: Array, safe: BoolArray, off_runway: BoolArray, *, title=None) -> Figure:
    """The P1 map on a refined partition: cells of different sizes drawn as rectangles ((C, 2) corners)."""
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    verts = np.stack(
        [
            np.stack([lower[:, 0], lower[:, 1]], 1),
            np.stack([upper[:, 0], lower[:, 1]], 1),
            np.stack([upper[:, 0], upper[:, 1]], 1),
            np.stack([lower[:, 0], upper[:, 1]], 1),
        ],
        axis=1,
    )
    colours = np.where(off_runway, OFF_RUNWAY, np.where(safe, SAFE, INCONCLUSIVE))
    # a (C, 4, 2) array is a valid sequence of polygons at runtime; the stub wants a Sequence
    ax.add_collection(PolyCollection(verts, facecolors=colours, edgecolors="none"))  # type: ignore[arg-type]
    ax.set_xlim(lower[:, 0].min(), upper[:, 0].max())
    ax.set_ylim(lower[:, 1].min(), upper[:, 1].max())
    _runway(ax)
    area = np.prod(upper - lower, axis=1)
    on = ~off_runway
    share = area[on & safe].sum() / area[on].sum() if on.any() else 0.0
    ax.set_title(title or f"P1 after refinement: {100 * share:.1f}% of the runway area certified safe")
    _legend(fig)
    return fig


def _legend(fig):
    handles = [
        Patch(color=SAFE, label="safe (certified)"),
        Patch(color=INCONCLUSIVE, label="inconclusive"),
        Patch(color=OFF_RUNWAY, label="off runway (|p| > 10 m)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize="small", frameon=False)


def _runway(ax, ylabel=True):
    for edge in (-RUNWAY_HALF_WIDTH, RUNWAY_HALF_WIDTH):
        ax.axvline(edge, color="black", linestyle="--", linewidth=0.9)
    ax.set_xlabel("crosstrack error p (m)")
    if ylabel:
        ax.set_ylabel("heading error θ (degrees)")
