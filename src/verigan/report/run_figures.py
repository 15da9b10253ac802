"""The figures of `verigan run`'s report from the pipeline's results, in order: title -> matplotlib Figure."""

from __future__ import annotations

import numpy as np

from verigan.reach.analysis import ReachResult


def run_figures(problem, grid, table, reach: ReachResult, recall, runs) -> dict:
    """The report's figures, in order: title -> matplotlib Figure (``reach``: the verdicts the run reports)."""
    from verigan.report import reach_figures as rf

    shape = grid.shape
    r1, r2 = reach.p1, reach.p2
    figs = {
        "P1: cells certified safe": rf.safe_map(
            grid.p_edges, grid.theta_edges, r1.safe.reshape(shape), reach.failure.reshape(shape)
        ),
        "P2: reachable sets": rf.reachable_sets(
            grid.p_edges,
            grid.theta_edges,
            r2.reach.reshape((-1, *shape)),
            int(r2.converged_step),
            steps_per_edge=problem.reach.steps_per_edge if problem.reach.method == "unrolled" else 1,
        ),
        "Control bounds": bounds_figure(grid, table, problem),
    }
    if recall is not None:
        from verigan.recall import extremes, radii, recall_curve
        from verigan.report import recall_figures as qf

        d = recall.distances
        r = radii(d.upper)
        figs["Recall curve"] = qf.recall_curves(r, {"generator": (recall_curve(d.upper, r), recall_curve(d.lower, r))})
        figs["Distance histogram"] = qf.distance_histograms({"generator": d})
        closest, furthest = extremes(d.upper, k=4)
        pick = np.r_[closest, furthest]
        # the generated images are the attained points of the certified upper bounds, drawn for comparison
        figs["Closest and furthest held-out images"] = qf.image_pairs(
            recall.images[pick],
            recall.generated[pick],
            d.upper[pick],
            [f"closest {i + 1}" for i in range(len(closest))] + [f"furthest {i + 1}" for i in range(len(furthest))],
        )
    if runs is not None:
        from verigan.report import simulate_figures as sf

        figs["Closed-loop trajectories"] = sf.trajectories(runs)
        figs["Controller predictions"] = sf.predictions(runs)
    return figs


def bounds_figure(grid, table, problem):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    shape = grid.shape
    for ax, name, values in ((axes[0], "φ_min", table.phi_min), (axes[1], "φ_max", table.phi_max)):
        v = values.reshape(shape)
        mesh = ax.pcolormesh(grid.p_edges, grid.theta_edges, np.ma.masked_invalid(v).T, cmap="coolwarm", shading="flat")
        fig.colorbar(mesh, ax=ax, label=f"{name} (deg)")
        ax.set_xlabel(f"{problem.state_names[0]}")
        ax.set_title(f"certified {name} per cell")
    axes[0].set_ylabel(f"{problem.state_names[1]}")
    return fig
