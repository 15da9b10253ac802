"""``verigan run``: the whole pipeline on a problem (a TOML file, or the embedded taxi default) with a report.

Writes ``OUT/report.html`` (self-contained), ``OUT/summary.json`` and ``OUT/bounds.npz`` (readable by
``verigan reach``); finished work is kept in ``OUT/store`` so a rerun reuses it and a killed run resumes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from verigan._errors import InputError
from verigan.cli._options import grid_option, progress_bar, search_options, workers_option


@click.command()
@click.argument("config", required=False, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out",
    type=click.Path(path_type=Path),
    default=Path("runs/default"),
    show_default=True,
    help="Output folder (report.html, summary.json, bounds.npz, store/).",
)
@grid_option()
@search_options()
@click.option("--latent-bound", type=float, default=None, help="Latent box [-B, B]².")
@click.option("--chunk-size", type=int, default=None, help="Cells per stored, independent chunk.")
@click.option("--recall-images", type=int, default=None, help="Held-out rendered images for recall (0: skip).")
@click.option("--recall-max-splits", type=int, default=None, help="Splits per recall image.")
@click.option("--simulate/--no-simulate", default=None, help="Closed-loop simulations (taxi only).")
@click.option("--seed", type=int, default=None, help="Seed of the held-out set and the simulations.")
@click.option(
    "--method",
    type=click.Choice(["paper", "subcell", "unrolled"]),
    default=None,
    help="Reachability method (overrides the problem's [reach] method; the embedded default: subcell, budget 0).",
)
@click.option("--steps-per-edge", type=click.IntRange(min=1), default=None, help="unrolled: control steps per edge.")
@click.option("--budget", type=click.FloatRange(min=0.0), default=None, help="Seconds of sub-cell refinement.")
@workers_option("Processes for the bounds.")
@click.option(
    "--ray",
    "ray_address",
    default=None,
    metavar="ADDRESS",
    help="Compute the bounds on a Ray cluster instead (same results): local (start one here), auto (the one "
    "`ray start --head` started), HOST:PORT or ray://HOST:10001. Needs pip install 'verigan[ray]'.",
)
def cli(
    config,
    out,
    grid,
    search_changes,
    latent_bound,
    chunk_size,
    recall_images,
    recall_max_splits,
    simulate,
    seed,
    method,
    steps_per_edge,
    budget,
    workers,
    ray_address,
):
    """The whole pipeline with an HTML report: control bounds, P1, P2, recall, simulations.

    Without CONFIG: the embedded taxi problem with verigan's shipped controller and generator on a 64 × 64
    grid (1–2 minutes on two idle cores). With CONFIG: a TOML problem of your own (see examples/taxi.toml).
    """
    from verigan.pipeline import problem as pb
    from verigan.pipeline.run import run

    if ray_address is not None:
        from verigan._parallel import require_ray

        require_ray(ray_address)
    problem = pb.load_problem(config) if config is not None else pb.embedded_problem()
    changes = {
        k: v
        for k, v in dict(
            search_changes,
            chunk_size=chunk_size,
            recall_images=recall_images,
            recall_max_splits=recall_max_splits,
            simulate=simulate,
            seed=seed,
        ).items()
        if v is not None
    }
    settings = pb.replace_settings(problem.settings, changes, source="command line")
    fields = {"settings": settings}
    if grid is not None:
        if min(grid) < 1 or max(grid) > pb.MAX_GRID:
            raise InputError(f"--grid {grid[0]} {grid[1]}: must be positive and at most {pb.MAX_GRID} a side")
        fields["grid"] = tuple(grid)
    if latent_bound is not None:
        if not 0 < latent_bound < float("inf"):
            raise InputError(f"--latent-bound {latent_bound}: must be positive and finite")
        fields["latent_bound"] = latent_bound
    if method is not None or steps_per_edge is not None or budget is not None:
        rs = problem.reach
        m = method or rs.method
        steps = steps_per_edge or (rs.steps_per_edge if m == rs.method else (2 if m == "unrolled" else 1))
        if steps > 1 and m != "unrolled":
            raise InputError(f"--steps-per-edge {steps}: only --method unrolled takes more than one step")
        if m != "paper" and not problem.taxi:
            raise InputError(f"--method {m}: needs the taxi dynamics (it carries boxes through its steps)")
        fields["reach"] = dataclasses.replace(
            rs, method=m, steps_per_edge=steps, budget=rs.budget if budget is None else budget
        )
    problem = dataclasses.replace(problem, **fields)

    click.echo(
        f"verigan run: {problem.name}, grid {problem.grid[0]} x {problem.grid[1]}, tol {settings.search.tol:g}, "
        f"max {settings.search.max_splits} splits, {settings.recall_images} recall images -> {out}",
        err=True,
    )
    with progress_bar() as bar:
        tasks = {}

        def progress(stage, done, total):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.update(tasks[stage], completed=done, total=total)

        summary = run(problem, out, workers=workers, ray_address=ray_address, progress=progress)
    h = summary["headline"]
    share = h["p1_safe_share"]
    click.echo(
        f"P1      {h['p1_safe_cells']} of {h['p1_cells_inside_safe_set']} cells certified safe"
        + (f" ({100 * share:.1f}%)" if share is not None else "")
    )
    t = h["p2_convergence_time_s"]
    click.echo(f"P2      {'not converged' if t is None else f'converged after {t:g} s'}")
    if h["recall_certified_lower"] is not None:
        click.echo(
            f"recall  at r_max = {h['r_max']:g}: {100 * h['recall_certified_lower']:.1f}% certified "
            f"(at most {100 * h['recall_certified_upper']:.1f}%)"
        )
    for stage, why in summary["skipped"].items():
        click.echo(f"note: {stage} skipped: {why}")
    click.echo(
        f"total   {summary['timings_s']['total']:.1f} s (reused {summary['bounds']['reused_chunks']} of "
        f"{summary['bounds']['chunks']} bound chunks)"
    )
    click.echo(f"wrote {summary['files']['report']}")
    click.echo(f"wrote {summary['files']['summary']}")
