"""``verigan reach``: closed-loop reachability: the P1 safe map and the P2 reachable sets.

Reads the per-cell control bounds written by ``verigan bounds`` (``--bounds``), or computes them from the
network (``--network`` with ``--grid``; stored chunk by chunk as they finish, so a killed run loses nothing),
builds the successor graph and writes ``--out`` (.npz) with the figures beside it (``<stem>_safe.png/.pdf``,
``<stem>_p2.png/.pdf``). ``--method paper`` is the paper's graph (the corner rule on each cell, closed and
clamped overlaps); ``subcell`` and ``unrolled`` refine it with the network (`verigan.reach.multistep`).
``--refine N`` re-verifies inconclusive cells in 2 × 2 sub-cells for N rounds (P1 only, paper graph).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import (
    flags_problem,
    flux_note,
    grid_option,
    initial_region_options,
    network_conventions,
    network_sha256,
    require_finite,
    search_options,
    state_box_options,
    workers_option,
    write_npz,
)
from verigan.optimize.search import Search
from verigan.pipeline.box_bounds import StoredBounds
from verigan.pipeline.networks import load_networks
from verigan.pipeline.problem import (
    MAX_GRAPH_LEVEL,
    MAX_PIECES,
    MAX_SETS_LEVEL,
    PAPER_COEFFS,
    Problem,
    ReachSettings,
    embedded_problem,
)
from verigan.pipeline.reach_stage import reachability, refined_reachability
from verigan.pipeline.store import Store

METHODS = ("paper", "subcell", "unrolled")  # as verigan.reach.multistep.METHODS


TAXI = embedded_problem()
"""The paper's taxi problem: the defaults of the options that describe one."""

BUDGET = 600.0
"""Default seconds of refinement: a 128 × 128 table's refinement never settles in a working day, and most of
what it wins comes in its first rounds (bench/README.md, session 12)."""


@click.command()
@click.option(
    "--bounds",
    "bounds_path",
    default=None,
    type=click.Path(path_type=Path),
    help="Per-cell control bounds (.npz from `verigan bounds`); without it they are computed from --network.",
)
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(path_type=Path),
    help="Where to write the results (.npz); figures go beside it.",
)
@initial_region_options
@click.option(
    "--max-steps", type=click.IntRange(min=0), default=TAXI.max_steps, show_default=True, help="P2 steps (1 s each)."
)
@click.option(
    "--grid-exit",
    type=click.Choice(["clamp", "fail"]),
    default="clamp",
    show_default=True,
    help="Successor boxes past the grid: clamp to the edge cells (paper) or count leaving in θ as failure.",
)
@click.option(
    "--margin",
    type=click.FloatRange(min=0.0),
    default=0.0,
    show_default=True,
    help="Widen successor boxes outward by this much (m, degrees); 0 is the paper's rule.",
)
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write the PNG and PDF figures.")
@click.option("--refine", type=click.IntRange(min=0), default=0, show_default=True, help="Refinement rounds.")
@click.option(
    "--network",
    "network_path",
    type=click.Path(path_type=Path),
    default=None,
    help="The full network (z1, z2, p, θ) -> outputs: computes the table without --bounds; needed by "
    "subcell, unrolled and --refine.",
)
@click.option(
    "--coeffs",
    nargs=2,
    type=float,
    default=PAPER_COEFFS,
    show_default=True,
    metavar="C1 C2",
    help="Steering law φ = C1·out1 + C2·out2 (degrees) for a two-output network.",
)
@click.option(
    "--latent-bound",
    type=click.FloatRange(min=0.0),
    default=TAXI.latent_bound,
    show_default=True,
    help="With --network: latent box [-B, B]² (as `verigan bounds`).",
)
@search_options(Search())
@click.option(
    "--refine-cells",
    "max_cells",
    type=click.IntRange(min=1),
    default=None,
    help="Split at most this many cells per round, largest successor boxes first (default: all).",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default=None,
    help="paper: the paper's graph; subcell: successors of certified sub-cells; unrolled: --steps-per-edge "
    "control steps per edge without snapping [default: paper with --bounds, unrolled with --network alone].",
)
@click.option(
    "--steps-per-edge",
    type=click.IntRange(min=1),
    default=None,
    help="unrolled: control steps per graph edge [default: 2].",
)
@click.option(
    "--budget",
    type=click.FloatRange(min=0.0),
    default=BUDGET,
    show_default=True,
    help="subcell/unrolled: seconds of refinement after which no new batch of cells starts; what a budget buys "
    "depends on the machine's speed (inf: until nothing is left to refine, the same on every machine, which on "
    "a 128 × 128 table can take days).",
)
@click.option(
    "--max-level",
    type=click.IntRange(min=0, max=6),
    default=2,
    show_default=True,
    help="subcell/unrolled: finest sub-cells, 2^L × 2^L per cell.",
)
@click.option(
    "--graph-level",
    type=click.IntRange(min=0, max=MAX_GRAPH_LEVEL),
    default=None,
    help="subcell/unrolled: the graph's nodes are sub-cells, 2^G × 2^G per cell, each with its cell's bounds "
    "[default: the finest up to 2 whose edges fit].",
)
@click.option(
    "--pieces",
    nargs=2,
    type=click.IntRange(min=1, max=MAX_PIECES),
    default=ReachSettings.pieces,
    show_default=True,
    metavar="NT NF",
    help="subcell/unrolled: each step taken in NT heading × NF steering pieces (1 1: the corner rule's one box).",
)
@click.option(
    "--sets-level",
    type=click.IntRange(min=0, max=MAX_SETS_LEVEL),
    default=None,
    help="subcell/unrolled: P2's sets also propagated on sub-cells 2^S × 2^S per cell (the table's bounds, no "
    "graph) and intersected with the graph's [default: none].",
)
@click.option(
    "--batch",
    type=click.IntRange(min=1),
    default=256,
    show_default=True,
    help="subcell/unrolled: cells refined per batch.",
)
@click.option(
    "--sub-tol",
    type=click.FloatRange(min=0.0, min_open=True),
    default=None,
    help="subcell/unrolled: --tol for sub-cells and carried boxes [default: --tol].",
)
@click.option(
    "--sub-max-splits",
    type=click.IntRange(min=0),
    default=None,
    help="subcell/unrolled: --max-splits for sub-cells and carried boxes [default: --max-splits].",
)
@grid_option(type=click.IntRange(min=1), help="With --network and no --bounds: the grid (as `verigan bounds`).")
@state_box_options
@workers_option("Processes for the network's bounds.")
@click.option(
    "--store",
    "store_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder of finished bounds (resumable) [default: <out stem>_store beside --out].",
)
@network_conventions
def cli(
    bounds_path,
    out,
    init_p,
    init_theta,
    max_steps,
    grid_exit,
    margin,
    figures,
    refine,
    network_path,
    coeffs,
    latent_bound,
    search,
    max_cells,
    method,
    steps_per_edge,
    budget,
    max_level,
    graph_level,
    pieces,
    sets_level,
    batch,
    sub_tol,
    sub_max_splits,
    grid,
    p_range,
    theta_range,
    workers,
    store_dir,
    nnet_normalization,
    input_scale,
):
    """Closed-loop reachability: P1 safe map and P2 reachable sets.

    \b
    From a bounds table (the paper's graph):
      verigan reach --bounds bounds.npz --out reach.npz
    From the network, two control steps per edge:
      verigan reach --network FULL.nnet --nnet-normalization ignore
        --input-scale 1 1 6.366468343804353 17.248858791583547 --coeffs -0.74 -0.44 --latent-bound 0.8
        --grid 128 128 --method unrolled --steps-per-edge 2 --workers 2 --out reach.npz
    """
    if out.suffix != ".npz":
        raise InputError(f"--out {out}: expected a .npz path")
    if bounds_path is None and network_path is None:
        raise InputError("give --bounds (a table from `verigan bounds`) or --network (computes one)")
    if bounds_path is not None and out.resolve() == bounds_path.resolve():
        raise InputError(f"--out {out}: would overwrite --bounds")
    if method is None:
        method = "paper" if bounds_path is not None else "unrolled"
    if steps_per_edge is None:
        steps_per_edge = 2 if method == "unrolled" else 1
    if steps_per_edge != 1 and method != "unrolled":
        raise InputError(f"--steps-per-edge {steps_per_edge}: only --method unrolled takes more than one step")
    if method != "paper" and network_path is None:
        raise InputError(f"--method {method} needs --network (it bounds sub-cells and boxes with it)")
    if method != "paper" and refine:
        raise InputError("--refine goes with --method paper (subcell and unrolled refine by themselves)")
    if bounds_path is None and grid is None:
        raise InputError("--network without --bounds needs --grid N_P N_THETA")
    if bounds_path is not None and grid is not None:
        raise InputError("--grid goes with --network alone (a --bounds table has its own grid)")
    require_finite(p_range=p_range, theta_range=theta_range)
    if not (p_range[0] < p_range[1] and theta_range[0] < theta_range[1]):
        raise InputError(f"--p-range {p_range[0]:g} {p_range[1]:g} --theta-range {theta_range[0]:g} "
                         f"{theta_range[1]:g}: each lower end must be below its upper end")  # fmt: skip
    if refine and network_path is None:
        raise InputError("--refine needs --network (the full network whose control bounds are refined)")
    if np.isnan([*init_p, *init_theta]).any():
        raise InputError("--init-p and --init-theta must be numbers, not NaN")
    require_finite(margin=margin, coeffs=coeffs, latent_bound=latent_bound)
    if (refine or network_path is not None) and not latent_bound > 0:
        raise InputError(f"--network needs --latent-bound > 0, got {latent_bound}")
    sub = {k: v for k, v in {"tol": sub_tol, "max_splits": sub_max_splits}.items() if v is not None}
    reach = ReachSettings(
        method, steps_per_edge, budget, max_level, graph_level=graph_level,
        pieces=tuple(pieces), batch=batch, margin=margin, sets_level=sets_level,
        search=search.replace(**sub) if sub and method != "paper" else None,  # --sub-* only for refinement
    )  # fmt: skip
    problem = flags_problem(
        "verigan reach", {"network": network_path}, nnet_normalization, input_scale, p_range=p_range,
        theta_range=theta_range, search=search, settings={"grid_exit": grid_exit}, coeffs=tuple(coeffs),
        latent_bound=latent_bound, grid=TAXI.grid if grid is None else tuple(grid),
        initial_lower=(init_p[0], init_theta[0]), initial_upper=(init_p[1], init_theta[1]), max_steps=max_steps,
        reach=reach,
    )  # fmt: skip
    net = None
    if network_path is not None and (refine or method != "paper" or bounds_path is None):
        flux_note(network_path, nnet_normalization)
        net = load_networks(problem, one_output_is_phi=True).control
    store = Store(store_dir or out.with_name(f"{out.stem}_store"))
    stored = net is not None and (method != "paper" or bounds_path is None)
    with StoredBounds.of(problem, net, store, workers=workers) if stored else contextlib.nullcontext() as bounds_fn:
        _reach(problem, bounds_path, bounds_fn, net, out, budget, refine, max_cells, figures)


def _reach(problem: Problem, bounds_path, bounds_fn, net, out: Path, budget, refine, max_cells, figures) -> None:
    """The body of `cli`, inside the worker pool's lifetime: the table, `reach_stage.reachability` (and
    `reach_stage.refined_reachability`), the report lines, ``--out`` and the figures."""
    from verigan.reach import analysis
    from verigan.reach.cells import Grid, load_bounds

    network_path = None if problem.network is None else Path(problem.network.file)
    if bounds_path is not None:
        bounds = load_bounds(bounds_path)
        grid, table = bounds.grid, bounds.table
    else:
        grid, table = Grid(*problem.edges()), _network_table(problem, bounds_fn)
    (p_lo, t_lo), (p_hi, t_hi) = grid.domain
    (ip0, it0), (ip1, it1) = problem.initial_lower, problem.initial_upper
    if ip1 < p_lo or ip0 > p_hi or it1 < t_lo or it0 > t_hi:
        raise InputError(
            f"--init-p {ip0:g} {ip1:g} --init-theta {it0:g} {it1:g}: "
            f"the initial region lies outside the grid of {bounds_path} "
            f"(p ∈ [{p_lo:g}, {p_hi:g}] m, θ ∈ [{t_lo:g}, {t_hi:g}]°)"
        )
    grid_exit, max_steps, margin = problem.settings.grid_exit, problem.max_steps, problem.reach.margin
    start = time.perf_counter()
    reached = reachability(problem, table)
    seconds = time.perf_counter() - start
    graph, unusable, r1, r2 = reached.graph, reached.unusable, reached.p1, reached.p2
    init = (problem.initial_lower, problem.initial_upper)
    results = analysis.reach_arrays(reached, grid, *init, max_steps=max_steps, margin=margin)
    if bounds_path is not None:
        results["bounds_file"] = np.str_(str(bounds_path))
        results["bounds_sha256"] = np.str_(hashlib.sha256(bounds_path.read_bytes()).hexdigest())
    else:
        results.update(phi_min=table.phi_min.reshape(grid.shape), phi_max=table.phi_max.reshape(grid.shape))
    if network_path is not None:
        results["network_file"] = np.str_(str(network_path))
        results["network_sha256"] = np.str_(network_sha256(network_path))
    on = ~r1.off_runway
    source = bounds_path if bounds_path is not None else f"{network_path} (computed)"
    click.echo(f"bounds      {source}  grid {grid.shape[0]} x {grid.shape[1]}  ({graph.n_edges} edges)")
    click.echo(
        f"P1          {int(r1.safe.sum())} of {int(on.sum())} on-runway cells certified safe "
        f"({100 * r1.safe[on].mean():.1f}%)  [P1 and P2: {seconds:.2f} s]"
    )
    if r2.converged_step >= 0:
        t = r2.converged_step
        click.echo(f"P2          converged at step {t} ({int(r2.reach[t].sum())} cells)")
    else:
        click.echo(f"P2          not converged within {max_steps} steps")
    n_missing = int((graph.unknown & ~unusable).sum())
    if n_missing:
        click.echo(f"note: {n_missing} cells have no control bounds (NaN): P1 counts them as failing")
    if unusable.any():
        click.echo(
            f"note: {int(unusable.sum())} cells have bounds the corner rule cannot use (|φ| ≥ 90°, or headings "
            "turning past |θ| = 90° within a step): unknown, so P1 counts them as failing"
        )
    if r2.left_grid.any():
        click.echo(
            f"note: from step {int(np.argmax(r2.left_grid))} successor boxes reach past the grid "
            f"({'clamped to the edge cells' if grid_exit == 'clamp' else 'dropped: the sets are incomplete'})"
        )
    if r2.reached_unknown.any():
        click.echo(
            f"note: the reachable sets reach cells without bounds from step {int(np.argmax(r2.reached_unknown))}"
        )
    if problem.reach.method != "paper":
        results.update(_multistep(problem, table, reached, bounds_fn, budget))
    if refine:
        results.update(_refine(problem, table, r1, refine, net, network_path, max_cells))
    write_npz(out, results)
    click.echo(f"wrote {out}")
    if figures:
        _figures(out, results)


def _network_table(problem: Problem, boxes):
    """The grid's control table from the network: `bounds_stage.compute_bounds`, the stage of ``verigan run``
    (stored; a rerun finds finished chunks)."""
    from verigan.cli._options import progress_bar
    from verigan.pipeline.bounds_stage import compute_bounds

    start = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task("bounds", total=None)
        result = compute_bounds(
            problem, boxes, progress=lambda _, done, total: bar.update(task, completed=done, total=total)
        )
    click.echo(
        f"bounds      {result.table.partition.n_cells} cells: {result.found} stored, computed the rest in "
        f"{time.perf_counter() - start:.1f} s",
        err=True,
    )
    return result.table


def _multistep(problem: Problem, table, paper, bounds_fn, budget) -> dict:
    """``--method subcell|unrolled``: `reach_stage.refined_reachability`; its arrays, the paper's beside them."""
    from verigan.reach.analysis import reach_arrays

    method, steps, max_steps = problem.reach.method, problem.reach.steps_per_edge, problem.max_steps

    def progress(d):
        click.echo(
            f"refine      round {d['round']}: {d['cells']} cells to level {d['level']} ({d['changed']} changed), "
            f"{d['boxes']} boxes; P2 {d['p2_cells']} cells, P1 {d['p1_safe']} safe  [{d['seconds']:.0f} s]",
            err=True,
        )

    table_search = bounds_fn.search
    refined = refined_reachability(problem, table, paper, bounds_fn, progress)
    init = (problem.initial_lower, problem.initial_upper)
    results = reach_arrays(refined, table.partition.grid, *init, max_steps=max_steps, margin=problem.reach.margin)
    r1, r2, out = refined.p1, refined.p2, refined.outcome
    on = ~paper.failure
    edge = f"{steps}-step edges" if steps > 1 else "one-step edges"
    k, (n_t, n_f) = 1 << out.graph_level, out.pieces
    edge += f" over {k} × {k} sub-cells per cell, steps in {n_t} × {n_f} pieces"
    if out.sets_level is not None:
        edge += f", sets also on {1 << out.sets_level} × {1 << out.sets_level} sub-cells"
    click.echo(
        f"{method:11s} P1 {int(r1.safe[on].sum())} of {int(on.sum())} on-runway cells certified safe "
        f"({100 * r1.safe[on].mean():.1f}%; paper {int(paper.p1.safe[on].sum())})"
    )
    if r2.converged_step >= 0:
        paper_fixed = int(paper.p2.reach[-1].sum()) if paper.p2.converged_step >= 0 else -1
        click.echo(
            f"{method:11s} P2 fixed point over {edge}: converged at control step {int(results['converged_step'])} "
            f"({int(r2.reach[-1].sum())} cells; paper {paper_fixed})"
        )
    else:
        click.echo(f"{method:11s} P2 over {edge}: not converged within {max_steps} control steps")
    click.echo(
        f"{method:11s} {out.rounds} rounds, {out.boxes} boxes bounded ({bounds_fn.computed} computed, "
        f"{bounds_fn.found} stored), stopped: {out.stopped}  [{refined.seconds:.1f} s]"
    )
    engine = {
        "table": {"tol": table_search.tol, "max_splits": table_search.max_splits},
        "sub": {"latent_bound": bounds_fn.latent_bound, **dataclasses.asdict(bounds_fn.search)},
    }
    budget = np.float64(budget)
    return {
        **results,
        "budget": budget,
        "max_level": np.int64(problem.reach.max_level),
        "engine": np.str_(json.dumps(engine)),
    }


def _figures(out: Path, results: dict) -> None:
    from verigan.report import reach_figures

    figs = {
        "safe": reach_figures.safe_map(
            results["p_edges"], results["theta_edges"], results["safe"], results["off_runway"]
        ),
        "p2": reach_figures.reachable_sets(
            results["p_edges"],
            results["theta_edges"],
            results["reach"],
            int(results.get("converged_edge", results["converged_step"])),
            steps_per_edge=int(results["steps_per_edge"]),
        ),
    }
    if "refined_lower" in results:
        figs["refined"] = reach_figures.refined_safe_map(
            results["refined_lower"],
            results["refined_upper"],
            results["refined_safe"],
            results["refined_off_runway"],
        )
    for name, fig in figs.items():
        for ext in ("png", "pdf"):
            path = out.with_name(f"{out.stem}_{name}.{ext}")
            fig.savefig(path, dpi=150)
        click.echo(f"wrote {out.with_name(f'{out.stem}_{name}')}.png/.pdf")


def _refine(problem: Problem, table, r1, rounds, net, network_path, max_cells) -> dict:
    """``--refine N``: `verigan.reach.refine.refine_p1` with the control network ``net``; a line per round."""
    from verigan.cli._options import progress_bar
    from verigan.reach.analysis import refine_p1, refinement_arrays

    search = problem.settings.search

    def said(k, step, so_far):
        before, after, elapsed = so_far.shares[-2], so_far.shares[-1], so_far.seconds[-1]
        gain = 100 * (after - before)
        click.echo(
            f"refine {k}    split {step.split.size} cells, verified {step.verified} sub-cells in {elapsed:.1f} s; "
            f"safe area {100 * before:.2f}% -> {100 * after:.2f}% of the runway "
            f"(+{gain:.2f} points, {gain / max(elapsed, 1e-9):.3f} points per second)"
        )

    with progress_bar() as bar:
        task = bar.add_task("refine", total=None)
        refinement = refine_p1(
            table, r1.safe, net, rounds=rounds, safe_lower=problem.safe_lower, safe_upper=problem.safe_upper,
            search=search, latent_bound=problem.latent_bound, grid_exit=problem.settings.grid_exit,
            margin=problem.reach.margin, max_cells=max_cells,
            progress=lambda done, total: bar.update(task, completed=done, total=total), on_round=said,
        )  # fmt: skip
    if refinement.seconds.size < rounds:
        click.echo(f"refine {refinement.seconds.size + 1}    nothing left to refine")
    return refinement_arrays(refinement, network=str(network_path), latent_bound=problem.latent_bound, search=search)
