"""``verigan bounds``: certified per-cell control bounds over a 2-D state grid, resumable."""

from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import (
    flags_problem,
    flux_note,
    grid_option,
    network_conventions,
    progress_bar,
    require_finite,
    search_options,
    state_box_options,
    workers_option,
)
from verigan.optimize.search import Search
from verigan.pipeline.bounds_stage import compute_bounds, file_key, refuse_other_settings
from verigan.pipeline.box_bounds import StoredBounds
from verigan.pipeline.networks import load_networks
from verigan.pipeline.problem import MAX_GRID, PAPER_COEFFS, embedded_problem
from verigan.pipeline.store import Store


def parse_cells(spec: str | None, n_p: int, n_theta: int) -> tuple[slice, slice]:
    """``P0:P1,T0:T1`` (cell index ranges, half-open, either side may be empty) -> two slices."""
    if spec is None:
        return slice(0, n_p), slice(0, n_theta)
    try:
        parts = spec.split(",")
        if len(parts) != 2:
            raise ValueError
        out = []
        for part, n in zip(parts, (n_p, n_theta), strict=True):
            a, b = part.split(":")
            lo = int(a) if a.strip() else 0
            hi = int(b) if b.strip() else n
            if not 0 <= lo < hi <= n:
                raise InputError(f"--cells {spec!r}: range {lo}:{hi} is not inside 0:{n}")
            out.append(slice(lo, hi))
    except ValueError:
        raise InputError(f"--cells {spec!r}: expected P0:P1,T0:T1 (cell index ranges)") from None
    return out[0], out[1]


def _check_options(*, out: Path, **values) -> None:
    """One line per bad option, before any file is read: finite numbers and ranges that make sense; the
    folder of ``--out`` is created."""
    finite = ("latent_bound", "p_range", "theta_range", "coeffs", "image_scale", "image_shift")
    require_finite(**{name: values[name] for name in finite})
    rules = {
        "latent_bound": (lambda v: v > 0, "must be positive"),
        "grid": (lambda v: 1 <= min(v) and max(v) <= MAX_GRID, f"must be positive and at most {MAX_GRID} a side"),
        "p_range": (lambda v: v[0] < v[1], "must be increasing"),
        "theta_range": (lambda v: v[0] < v[1], "must be increasing"),
    }
    for name, (ok, what) in rules.items():
        if not ok(values[name]):
            raise InputError(f"--{name.replace('_', '-')} {_show(values[name])}: {what}")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected the .npz file to write")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create its folder ({e.strerror})") from None


def _show(value) -> str:
    return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in np.atleast_1d(value))


TAXI = embedded_problem()
"""The paper's taxi problem: the defaults of the options that describe one."""


@click.command()
@click.option("--network", type=click.Path(path_type=Path), help="Full network (z1, z2, p, θ) -> φ or (p̂, θ̂).")
@click.option("--generator", type=click.Path(path_type=Path), help="Compose on the fly: the generator G(z, s).")
@click.option("--controller", type=click.Path(path_type=Path), help="Compose on the fly: the image controller.")
@network_conventions
@click.option(
    "--coeffs",
    nargs=2,
    type=float,
    default=PAPER_COEFFS,
    show_default=True,
    metavar="C1 C2",
    help="Control law φ = C1·out1 + C2·out2 for a two-output network (ignored for one output).",
)
@click.option(
    "--image-scale",
    type=float,
    default=TAXI.image_scale,
    show_default=True,
    help="With --generator: controller sees scale·G + shift.",
)
@click.option("--image-shift", type=float, default=TAXI.image_shift, show_default=True)
@click.option("--latent-bound", type=float, default=TAXI.latent_bound, show_default=True, help="Latent box [-b, b]².")
@grid_option(default=(128, 128), help=None)
@state_box_options
@click.option("--cells", "cells", default=None, metavar="P0:P1,T0:T1", help="Only these cell index ranges.")
@search_options(Search())
@workers_option("Processes, each with one BLAS thread, working on chunks of --chunk cells.")
@click.option(
    "--chunk",
    type=click.IntRange(min=1),
    default=None,
    help="Cells per independent search and stored chunk (results never depend on it) [default: 64].",
)
@click.option(
    "--ray",
    "ray_address",
    default=None,
    metavar="ADDRESS",
    help="Compute the chunks on a Ray cluster instead (same results): local (start one here), auto (the one "
    "`ray start --head` started), HOST:PORT or ray://HOST:10001. Needs pip install 'verigan[ray]'.",
)
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="bounds.npz")
@click.option(
    "--store",
    "store_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder of finished chunks (resumable) [default: <out stem>_store beside --out].",
)
def cli(
    network,
    generator,
    controller,
    nnet_normalization,
    input_scale,
    coeffs,
    image_scale,
    image_shift,
    latent_bound,
    grid,
    p_range,
    theta_range,
    cells,
    search,
    workers,
    chunk,
    ray_address,
    out,
    store_dir,
):
    """Certified per-cell control bounds [φ_min, φ_max] over a (p, θ) grid × latent box.

    Input order (z1, z2, p, θ). Finished chunks are stored in --store and the cells written to --out as they
    complete (NaN = not yet computed); rerunning with the same settings skips them. The published network, as
    the paper read it:

    \b
      verigan bounds --network ../shared/models/published/full_mlp_supervised.nnet
        --nnet-normalization ignore --input-scale 1 1 6.366468343804353 17.248858791583547
        --latent-bound 0.8 --grid 128 128 --out bounds.npz
    """
    _check_options(
        latent_bound=latent_bound, p_range=p_range, theta_range=theta_range, grid=grid, coeffs=coeffs,
        image_scale=image_scale, image_shift=image_shift, out=out,
    )  # fmt: skip
    if ray_address is not None:
        from verigan._parallel import require_ray

        require_ray(ray_address)
    if (network is None) == (generator is None and controller is None):
        raise InputError("give either --network, or --generator and --controller")
    if network is None and (generator is None or controller is None):
        raise InputError("--generator and --controller go together")
    problem = flags_problem(
        "verigan bounds", {"network": network, "generator": generator, "controller": controller}, nnet_normalization,
        input_scale, p_range=p_range, theta_range=theta_range, search=search, image_scale=image_scale,
        image_shift=image_shift, coeffs=tuple(coeffs), latent_bound=latent_bound, grid=tuple(grid),
        settings=None if chunk is None else {"chunk_size": chunk},
    )  # fmt: skip
    for path in (network, generator, controller):
        if path is not None:
            flux_note(path, nnet_normalization)
    nets = load_networks(problem, one_output_is_phi=True)
    selection = parse_cells(cells, *grid)
    store = Store(store_dir or out.with_name(f"{out.stem}_store"))
    with StoredBounds.of(problem, nets.control, store, workers=workers, ray_address=ray_address) as boxes:
        refuse_other_settings(out, file_key(problem, boxes))
        result = _compute(problem, boxes, selection, out, store)
    wanted = np.zeros(grid, dtype=bool)
    wanted[selection] = True
    t = result.table
    done = wanted & np.isfinite(t.phi_min.reshape(grid))
    conv = t.converged.reshape(grid)[done]
    gaps = np.concatenate([t.gap_min.reshape(grid)[done], t.gap_max.reshape(grid)[done]])
    click.echo(
        f"wrote {out}: {int(done.sum())} cells, both bounds converged in {conv.mean():.1%}"
        if done.any()
        else f"wrote {out}"
    )
    if done.any():
        click.echo(f"gap (deg): median {np.median(gaps):.2e}, max {gaps.max():.3g}")


def _compute(problem, boxes, selection, out: Path, store: Store):
    """`bounds_stage.compute_bounds` with a progress bar and the lines saying what was found and computed."""
    search, start = problem.settings.search, time.monotonic()
    counts: list[int] = []
    with progress_bar() as bar:
        task = bar.add_task("cells", total=None)

        def progress(stage, done, total):
            if not counts:
                click.echo(
                    f"verigan bounds: {total - done} cells to compute ({done} already in {store.root}), "
                    f"tol {search.tol:g}, max {search.max_splits} splits per bound",
                    err=True,
                )
                counts.append(total - done)
            bar.update(task, completed=done - (total - counts[0]), total=counts[0])

        result = compute_bounds(problem, boxes, selection=selection, out=out, progress=progress)
    if counts and counts[0]:
        elapsed = time.monotonic() - start
        click.echo(f"computed {counts[0]} cells in {elapsed:.1f} s ({counts[0] / elapsed:.2f} cells/s)", err=True)
    return result
