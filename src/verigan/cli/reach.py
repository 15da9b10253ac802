"""``verigan reach``: closed-loop reachability from a bounds table: the P1 safe map and the P2 reachable sets.

Reads the per-cell control bounds written by ``verigan bounds``, builds the successor graph (the paper's
corner rule and closed, clamped overlaps), and writes ``--out`` (.npz) with the figures beside it
(``<stem>_safe.png/.pdf``, ``<stem>_p2.png/.pdf``). ``--refine N`` re-verifies inconclusive cells in 2 × 2
sub-cells for N rounds with the network (beyond the paper).
"""

from __future__ import annotations

import hashlib
import sys
import time
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError, ProblemError
from verigan.cli._options import load_network, network_conventions, require_finite, write_npz

PAPER_COEFFS = (-0.74, -0.44)


@click.command()
@click.option(
    "--bounds",
    "bounds_path",
    required=True,
    type=click.Path(path_type=Path),
    help="Per-cell control bounds (.npz from `verigan bounds`).",
)
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(path_type=Path),
    help="Where to write the results (.npz); figures go beside it.",
)
@click.option(
    "--init-p",
    nargs=2,
    type=float,
    default=(-10.0, 10.0),
    show_default=True,
    metavar="LO HI",
    help="P2 initial region, crosstrack error p (m).",
)
@click.option(
    "--init-theta",
    nargs=2,
    type=float,
    default=(-10.0, 10.0),
    show_default=True,
    metavar="LO HI",
    help="P2 initial region, heading error θ (degrees).",
)
@click.option("--max-steps", type=click.IntRange(min=0), default=50, show_default=True, help="P2 steps (1 s each).")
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
    help="The full network (z1, z2, p, θ) -> outputs, needed by --refine.",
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
    default=0.8,
    show_default=True,
    help="--refine: latent box [-B, B]² (as `verigan bounds`).",
)
@click.option(
    "--tol",
    type=click.FloatRange(min=0.0),
    default=1e-4,
    show_default=True,
    help="--refine: stop a cell's search at this gap (degrees).",
)
@click.option(
    "--max-splits",
    type=click.IntRange(min=0),
    default=1000,
    show_default=True,
    help="--refine: branch-and-bound splits per cell.",
)
@click.option(
    "--refine-cells",
    "max_cells",
    type=click.IntRange(min=1),
    default=None,
    help="Split at most this many cells per round, largest successor boxes first (default: all).",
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
    tol,
    max_splits,
    max_cells,
    nnet_normalization,
    input_scale,
):
    """Closed-loop reachability: P1 safe map and P2 reachable sets."""
    from verigan.reach import p1, p2, successors
    from verigan.reach.cells import load_bounds

    if out.suffix != ".npz":
        raise InputError(f"--out {out}: expected a .npz path")
    if out.resolve() == bounds_path.resolve():
        raise InputError(f"--out {out}: would overwrite --bounds")
    if refine and network_path is None:
        raise InputError("--refine needs --network (the full network whose control bounds are refined)")
    if np.isnan([*init_p, *init_theta]).any():
        raise InputError("--init-p and --init-theta must be numbers, not NaN")
    require_finite(margin=margin, coeffs=coeffs, latent_bound=latent_bound, tol=tol)
    if refine and not (latent_bound > 0 and tol > 0):
        raise InputError(f"--refine needs --latent-bound > 0 and --tol > 0, got {latent_bound} and {tol}")
    bounds = load_bounds(bounds_path)
    grid, table = bounds.grid, bounds.table
    part = table.partition
    (p_lo, t_lo), (p_hi, t_hi) = grid.domain
    if init_p[1] < p_lo or init_p[0] > p_hi or init_theta[1] < t_lo or init_theta[0] > t_hi:
        raise InputError(
            f"--init-p {init_p[0]:g} {init_p[1]:g} --init-theta {init_theta[0]:g} {init_theta[1]:g}: "
            f"the initial region lies outside the grid of {bounds_path} "
            f"(p ∈ [{p_lo:g}, {p_hi:g}] m, θ ∈ [{t_lo:g}, {t_hi:g}]°)"
        )
    start = time.perf_counter()
    try:
        graph = successors.from_table(table, grid_exit=grid_exit, margin=margin)
    except ProblemError as e:
        raise ProblemError(f"{bounds_path}: {e}", hint=e.hint) from None
    r1 = p1.solve(graph, part.off_runway())
    t_p1 = time.perf_counter() - start
    start = time.perf_counter()
    init = p2.initial_set(part, [init_p[0], init_theta[0]], [init_p[1], init_theta[1]], grid_exit=grid_exit)
    r2 = p2.solve(graph, init, max_steps=max_steps)
    t_p2 = time.perf_counter() - start

    results = dict(
        safe=r1.safe.reshape(grid.shape),
        failing=r1.failing.reshape(grid.shape),
        off_runway=r1.off_runway.reshape(grid.shape),
        reach=r2.reach.reshape((-1,) + grid.shape),
        converged_step=np.int64(r2.converged_step),
        left_grid=r2.left_grid,
        reached_unknown=r2.reached_unknown,
        p_edges=grid.p_edges,
        theta_edges=grid.theta_edges,
        init_p=np.array(init_p),
        init_theta=np.array(init_theta),
        max_steps=np.int64(max_steps),
        grid_exit=np.str_(grid_exit),
        margin=np.float64(margin),
        bounds_file=np.str_(str(bounds_path)),
        bounds_sha256=np.str_(hashlib.sha256(bounds_path.read_bytes()).hexdigest()),
    )
    on = ~r1.off_runway
    click.echo(f"bounds      {bounds_path}  grid {grid.shape[0]} x {grid.shape[1]}  ({graph.n_edges} edges)")
    click.echo(
        f"P1          {int(r1.safe.sum())} of {int(on.sum())} on-runway cells certified safe "
        f"({100 * r1.safe[on].mean():.1f}%)  [{t_p1:.2f} s]"
    )
    if r2.converged_step >= 0:
        t = r2.converged_step
        click.echo(f"P2          converged at step {t} ({int(r2.reach[t].sum())} cells)  [{t_p2:.2f} s]")
    else:
        click.echo(f"P2          not converged within {max_steps} steps  [{t_p2:.2f} s]")
    n_unknown = int(graph.unknown.sum())
    if n_unknown:
        click.echo(f"note: {n_unknown} cells have no control bounds (NaN): P1 counts them as failing")
    if r2.left_grid.any():
        click.echo(
            f"note: from step {int(np.argmax(r2.left_grid))} successor boxes reach past the grid "
            f"({'clamped to the edge cells' if grid_exit == 'clamp' else 'dropped: the sets are incomplete'})"
        )
    if r2.reached_unknown.any():
        click.echo(
            f"note: the reachable sets reach cells without bounds from step {int(np.argmax(r2.reached_unknown))}"
        )

    if refine:
        results.update(
            _refine(
                table,
                r1,
                refine,
                network_path,
                coeffs,
                latent_bound,
                tol,
                max_splits,
                max_cells,
                grid_exit,
                margin,
                nnet_normalization,
                input_scale,
            )
        )

    write_npz(out, results)
    click.echo(f"wrote {out}")
    if figures:
        _figures(out, results)


def _figures(out: Path, results: dict) -> None:
    from verigan.report import reach_figures

    figs = {
        "safe": reach_figures.safe_map(
            results["p_edges"], results["theta_edges"], results["safe"], results["off_runway"]
        ),
        "p2": reach_figures.reachable_sets(
            results["p_edges"], results["theta_edges"], results["reach"], int(results["converged_step"])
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


def _refine(
    table,
    r1,
    rounds,
    network_path,
    coeffs,
    latent_bound,
    tol,
    max_splits,
    max_cells,
    grid_exit,
    margin,
    nnet_normalization,
    input_scale,
) -> dict:
    """``--refine N``: N rounds of `verigan.reach.refine.refine_round`, P1 after each; timings and shares."""
    from verigan.reach import p1, refine, successors

    net = load_network(network_path, nnet_normalization, input_scale)
    if net.n_inputs != 4:
        raise InputError(f"{network_path}: takes {net.n_inputs} inputs, expected 4 (z1, z2, p, θ)")
    if net.n_outputs == 2:
        net = net.then_affine(np.array([coeffs]))
    elif net.n_outputs != 1:
        raise InputError(f"{network_path}: has {net.n_outputs} outputs, expected 2 (p̂, θ̂) or 1 (φ)")
    safe = r1.safe
    shares = [refine.safe_area_share(table.partition, safe)]
    seconds, verified, cells = [], [], [table.partition.n_cells]
    for k in range(1, rounds + 1):
        which = refine.select_cells(table, safe, max_cells=max_cells)
        start = time.perf_counter()
        with click.progressbar(length=4 * which.size, label=f"refine {k}", file=sys.stderr) as bar:
            step = refine.refine_round(
                table,
                safe,
                net,
                which=which,
                latent_bound=latent_bound,
                tol=tol,
                max_splits=max_splits,
                progress=lambda cells, _bounds: bar.update(len(cells)),
            )
        elapsed = time.perf_counter() - start
        if step.verified == 0:
            click.echo(f"refine {k}    nothing left to refine")
            break
        table = step.table
        graph = successors.from_table(table, grid_exit=grid_exit, margin=margin)
        safe = p1.solve(graph, table.partition.off_runway()).safe
        shares.append(refine.safe_area_share(table.partition, safe))
        seconds.append(elapsed)
        verified.append(step.verified)
        cells.append(table.partition.n_cells)
        gain = 100 * (shares[-1] - shares[-2])
        click.echo(
            f"refine {k}    split {step.split.size} cells, verified {step.verified} sub-cells "
            f"in {elapsed:.1f} s; "
            f"safe area {100 * shares[-2]:.2f}% -> {100 * shares[-1]:.2f}% of the runway "
            f"(+{gain:.2f} points, {gain / max(elapsed, 1e-9):.3f} points per second)"
        )
    part = table.partition
    return dict(
        refined_lower=part.lower,
        refined_upper=part.upper,
        refined_base=part.base,
        refined_phi_min=table.phi_min,
        refined_phi_max=table.phi_max,
        refined_safe=safe,
        refined_off_runway=part.off_runway(),
        refine_safe_share=np.array(shares),
        refine_seconds=np.array(seconds),
        refine_verified=np.array(verified, dtype=np.int64),
        refine_cells=np.array(cells, dtype=np.int64),
        refine_network=np.str_(str(network_path)),
        refine_settings=np.array([latent_bound, tol, max_splits]),
    )
