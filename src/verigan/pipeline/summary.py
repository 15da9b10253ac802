"""The schema of ``summary.json``: the headline numbers and each stage's figures, from the stages' results
(what the report shows and what a script reads)."""

from __future__ import annotations

import math
import platform
from importlib import metadata
from typing import Any

import numpy as np

from verigan.pipeline.bounds_stage import BoundsResult
from verigan.pipeline.problem import Problem
from verigan.pipeline.simulate_stage import SIM_DURATION, SIM_STARTS_P
from verigan.reach.analysis import ReachResult, RefinedReach


def versions() -> dict:
    out: dict[str, str | None] = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("verigan", "numpy", "scipy", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _share(mask, within) -> float | None:
    return float(mask[within].mean()) if within.any() else None


def summary_of(
    problem: Problem, bounds: BoundsResult, reach: ReachResult, recall, runs, skipped: dict, sources: dict,
    timings: dict, run: dict,
) -> dict[str, Any]:  # fmt: skip
    """The summary of one run (``files`` and the report's timing are added when they are written)."""
    table = bounds.table
    r1, r2 = reach.p1, reach.p2
    on = ~reach.failure
    s = problem.settings
    steps = problem.reach.steps_per_edge if problem.reach.method == "unrolled" else 1
    converged_step = steps * int(r2.converged_step) if r2.converged_step >= 0 else -1
    (p_lo, _), (p_hi, _) = problem.safe_lower, problem.safe_upper  # the simulations stay inside the safe box in p
    gaps = np.concatenate([table.gap_min, table.gap_max])
    known = np.isfinite(gaps)
    summary: dict[str, Any] = {
        "problem": problem.name,
        "source": problem.source,
        "headline": {
            "p1_safe_share": _share(r1.safe, on),
            "p1_safe_cells": int(r1.safe.sum()),
            "p1_cells_inside_safe_set": int(on.sum()),
            "p2_converged_step": converged_step if converged_step >= 0 else None,
            "p2_convergence_time_s": float(converged_step) if converged_step >= 0 else None,
            "p2_final_cells": int(r2.reach[-1].sum()),
            "reach_method": problem.reach.method,
            "steps_per_edge": steps,
            "r_max": s.r_max,
            "recall_certified_lower": None if recall is None else float(np.mean(recall.distances.upper <= s.r_max)),
            "recall_certified_upper": None if recall is None else float(np.mean(recall.distances.lower <= s.r_max)),
            "recall_sampled": None if recall is None else float(np.mean(recall.sampled <= s.r_max)),
        },
        "bounds": {
            "cells": int(table.phi_min.size),
            "both_converged_share": float(table.converged.mean()),
            "median_gap_deg": float(np.median(gaps[known])) if known.any() else None,
            "max_gap_deg": float(gaps[known].max()) if known.any() else None,
            "unknown_cells": int(table.unknown().sum()),
            "unusable_cells": int(reach.unusable.sum()),
            "store_key": bounds.key,
            "chunks": bounds.chunks,
            "computed_chunks": bounds.computed_chunks,
            "reused_chunks": bounds.reused_chunks,
        },
        "reach": {
            "edges": int(reach.graph.n_edges),
            "p2_steps": int(r2.reach.shape[0] - 1),
            "p2_left_grid": bool(r2.left_grid.any()),
            "p2_reached_unknown": bool(r2.reached_unknown.any()),
            "method": problem.reach.method,
            "steps_per_edge": steps,
            **_refinement(reach),
        },
        "recall": None
        if recall is None
        else {
            "images": int(len(recall.distances.upper)),
            "converged_share": float(recall.distances.converged.mean()),
            "median_upper": float(np.median(recall.distances.upper)),
            "store_key": recall.key,
        },
        "simulate": None
        if runs is None
        else {
            name: {
                "starts_p_m": list(SIM_STARTS_P),
                "duration_s": SIM_DURATION,
                "stayed_on_runway": int(((t.p >= p_lo) & (t.p <= p_hi)).all(axis=1).sum()),
                "final_abs_p_m": [float(v) for v in np.abs(t.p[:, -1])],
                "final_p_m": [float(v) for v in t.p[:, -1]],
                "final_theta_deg": [float(v) for v in t.theta[:, -1]],
            }
            for name, t in runs.items()
        },
        "skipped": skipped,
        "settings": problem.to_dict(),
        "run": run,
        "networks": sources,
        "versions": versions(),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "files": {},
    }
    return summary


def _refinement(reach: ReachResult) -> dict:
    """A `RefinedReach`'s figures, the paper's verdicts on the same table beside them (nothing for the paper's)."""
    if not isinstance(reach, RefinedReach):
        return {}
    paper, out = reach.paper, reach.outcome
    return {
        "rounds": out.rounds,
        "boxes": out.boxes,
        "boxes_computed": reach.boxes_computed,
        "stopped": out.stopped,
        "graph_level": out.graph_level,
        "sets_level": out.sets_level,
        "paper_p1_safe_cells": int(paper.p1.safe[~paper.failure].sum()),
        "paper_p2_final_cells": int(paper.p2.reach[-1].sum()),
        "paper_p2_converged_step": int(paper.p2.converged_step),
    }


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    raise TypeError(f"not JSON-able: {type(value).__name__}")
