"""The whole pipeline on a `Problem`, `run`: the stages chained — networks (`networks`), control bounds
(`bounds_stage`, stored, resumable), P1 and P2 (`reach_stage`), recall on a held-out rendered set
(`recall_stage`), closed-loop simulations (`simulate_stage`) — then ``summary.json``, the HTML report
(`verigan.report.run_figures`) and the result files ``bounds.npz`` and ``reach.npz``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from verigan._errors import InputError
from verigan.pipeline.bounds_stage import compute_bounds
from verigan.pipeline.box_bounds import StoredBounds
from verigan.pipeline.networks import load_networks
from verigan.pipeline.problem import Problem
from verigan.pipeline.reach_stage import reachability, refined_reachability, save_reach
from verigan.pipeline.recall_stage import compute_recall
from verigan.pipeline.simulate_stage import simulations
from verigan.pipeline.store import Progress, Store, no_progress, write_bytes_atomic
from verigan.pipeline.summary import json_default, summary_of


def run(
    problem: Problem,
    out: Path,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: Progress = no_progress,
) -> dict:
    """Run every stage and write ``out/summary.json``, ``out/report.html`` and ``out/bounds.npz``.

    Arguments:
        problem: what to verify and how hard (`Problem.settings`).
        out: the output folder; ``out/store`` keeps finished chunks, so a rerun or a restart after a kill
            reuses them.
        workers: processes for the control bounds (results identical to 1); ray_address: use Ray instead.
        progress: ``progress(stage, done, total)``.

    Returns:
        The summary (as written to summary.json).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; the output is a folder (report.html, summary.json, store/)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create the output folder ({e.strerror})") from None
    store = Store(out / "store")
    timings = {}
    start = time.perf_counter()
    nets = load_networks(problem)
    timings["load"] = time.perf_counter() - start

    with StoredBounds.of(problem, nets.control, store, workers=workers, ray_address=ray_address) as boxes:
        start = time.perf_counter()
        bounds_path = out / "bounds.npz"
        bounds = compute_bounds(problem, boxes, out=bounds_path, progress=progress)
        timings["bounds"] = time.perf_counter() - start
        table = bounds.table
        grid = table.partition.grid

        start = time.perf_counter()
        s = problem.settings
        reach = reachability(problem, table)
        reach_path = out / "reach.npz"
        save_reach(reach_path, problem, reach)
        if problem.reach.method != "paper":
            reach = refined_reachability(
                problem, table, reach, boxes, progress=lambda d: progress("refine", d["round"], d["round"] + 1)
            )
    timings["reach"] = time.perf_counter() - start

    recall = None
    skipped = {}
    if nets.generator is None:
        skipped["recall"] = skipped["simulate"] = "a full network was given (no generator of its own)"
    elif not problem.taxi:
        skipped["recall"] = skipped["simulate"] = "the rendered observations exist for the taxi problem only"
    elif nets.generator.n_outputs != 128:
        skipped["recall"] = skipped["simulate"] = "the renderer makes 8×16 images; the generator's differ"
    if "recall" not in skipped and s.recall_images > 0 and nets.generator is not None:
        start = time.perf_counter()
        recall = compute_recall(problem, nets.generator, store, progress)
        timings["recall"] = time.perf_counter() - start
    elif "recall" not in skipped:
        skipped["recall"] = "recall_images = 0"
    runs = None
    if "simulate" not in skipped and s.simulate and nets.controller is not None:
        start = time.perf_counter()
        progress("simulate", 0, 1)
        runs = simulations(problem, nets)
        progress("simulate", 1, 1)
        timings["simulate"] = time.perf_counter() - start
    elif "simulate" not in skipped:
        skipped["simulate"] = "simulate = false" if not s.simulate else "the controller does not give (p̂, θ̂)"

    run_info = {"workers": workers, "ray": ray_address}
    summary = summary_of(problem, bounds, reach, recall, runs, skipped, nets.sources, timings, run_info)
    start = time.perf_counter()
    from verigan.report.html import report_page
    from verigan.report.run_figures import run_figures

    figures = run_figures(problem, grid, table, reach, recall, runs)

    summary["timings_s"]["report"] = round(time.perf_counter() - start, 3)
    summary["timings_s"]["total"] = round(sum(v for k, v in summary["timings_s"].items()), 3)
    summary["files"] = {
        "report": str(out / "report.html"),
        "summary": str(out / "summary.json"),
        "bounds": str(bounds_path),
        "reach": str(reach_path),
        "store": str(store.root),
    }
    page = report_page(summary, figures)
    write_bytes_atomic(out / "report.html", page.encode())
    write_bytes_atomic(out / "summary.json", (json.dumps(summary, indent=2, default=json_default) + "\n").encode())
    return summary
