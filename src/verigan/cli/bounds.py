"""``verigan bounds``: certified per-cell control bounds over a 2-D state grid, resumable."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError, StoreError
from verigan.cli._options import (
    control_network,
    load_network,
    network_conventions,
    network_sha256,
    progress_bar,
    require_finite,
    search_options,
    workers_option,
)
from verigan.optimize.search import Search
from verigan.pipeline.problem import MAX_GRID, PAPER_COEFFS, embedded_problem

BOUNDS_VERSION = 7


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


def _write_atomic(path: Path, arrays: dict) -> None:
    from verigan.pipeline.store import write_npz_atomic

    write_npz_atomic(path, arrays)


def _resume(out: Path, settings_hash: str, shape) -> dict | None:
    from verigan.reach.cells import load_bounds

    if not out.exists():
        return None
    previous = load_bounds(out)
    stored = previous.settings.get("settings_hash")
    if stored is None or str(stored) != settings_hash:
        raise StoreError(
            f"{out}: exists with different settings (network, grid, tolerance or conventions)",
            hint="give another --out, or delete the file to start over",
        )
    t = previous.table
    return {
        "phi_min": t.phi_min.reshape(shape),
        "phi_max": t.phi_max.reshape(shape),
        "gap_min": t.gap_min.reshape(shape),
        "gap_max": t.gap_max.reshape(shape),
        "converged": t.converged.reshape(shape),
        "n_splits_min": np.asarray(previous.settings.get("n_splits_min", np.zeros(shape))).reshape(shape),
        "n_splits_max": np.asarray(previous.settings.get("n_splits_max", np.zeros(shape))).reshape(shape),
    }


def _chunk_job(args):
    network, lower, upper, search, latent_bound = args
    from verigan.optimize import control_bounds

    return control_bounds(network, lower, upper, search, latent_bound=latent_bound, chunk=len(lower))


def _on_ray(net, lo, hi, search, latent_bound, chunk, address, progress) -> None:
    """`control_bounds` of consecutive chunks of ``chunk`` cells as Ray tasks: the chunks `control_bounds` takes
    in one process, each an independent search, so the results are identical."""
    from verigan._parallel import on_ray, spans

    chunks = [np.arange(len(lo))[sl] for sl in spans(len(lo), chunk)]
    jobs = [(net, lo[sp], hi[sp], search, latent_bound) for sp in chunks]
    for k, part in on_ray(_chunk_job, jobs, address):
        progress(chunks[k], part)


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
@click.option("--grid", nargs=2, type=int, default=(128, 128), show_default=True, metavar="N_P N_THETA")
@click.option(
    "--p-range",
    nargs=2,
    type=float,
    default=(TAXI.state_lower[0], TAXI.state_upper[0]),
    show_default=True,
    metavar="P0 P1",
)
@click.option(
    "--theta-range",
    nargs=2,
    type=float,
    default=(TAXI.state_lower[1], TAXI.state_upper[1]),
    show_default=True,
    metavar="T0 T1",
)
@click.option("--cells", "cells", default=None, metavar="P0:P1,T0:T1", help="Only these cell index ranges.")
@search_options(Search())
@workers_option("Processes, each with one BLAS thread, working on chunks of --chunk cells.")
@click.option(
    "--chunk",
    type=click.IntRange(min=1),
    default=None,
    help="Cells per independent search, the same for any --workers [default: an eighth of the selected cells, "
    "at most 256].",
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
):
    """Certified per-cell control bounds [φ_min, φ_max] over a (p, θ) grid × latent box.

    Input order (z1, z2, p, θ). Finished cells are written to --out as they complete (NaN = not yet
    computed); rerunning with the same settings skips them. The published network, as the paper read it:

    \b
      verigan bounds --network ../shared/models/published/full_mlp_supervised.nnet
        --nnet-normalization ignore --input-scale 1 1 6.366468343804353 17.248858791583547
        --latent-bound 0.8 --grid 128 128 --out bounds.npz
    """
    from verigan.optimize import control_bounds
    from verigan.reach.cells import Grid, bounds_arrays

    _check_options(
        latent_bound=latent_bound, p_range=p_range, theta_range=theta_range, grid=grid, coeffs=coeffs,
        image_scale=image_scale, image_shift=image_shift, out=out,
    )  # fmt: skip
    if ray_address is not None:
        from verigan._parallel import require_ray

        require_ray(ray_address)
    if (network is None) == (generator is None and controller is None):
        raise InputError("give either --network, or --generator and --controller")
    if network is None:
        if generator is None or controller is None:
            raise InputError("--generator and --controller go together")
        from verigan.networks.compose import compose

        g = load_network(generator, nnet_normalization, input_scale)
        c = load_network(controller, nnet_normalization, None)
        net = compose(g, c, image_scale=image_scale, image_shift=image_shift)
        sources = {
            "generator": str(generator),
            "generator_sha256": network_sha256(generator),
            "controller": str(controller),
            "controller_sha256": network_sha256(controller),
        }
    else:
        net = load_network(network, nnet_normalization, input_scale)
        sources = {"network": str(network), "network_sha256": network_sha256(network)}
    net = control_network(net, coeffs, network or f"{generator} ∘ {controller}")
    n_p, n_t = grid
    p_edges = np.linspace(p_range[0], p_range[1], n_p + 1)
    t_edges = np.linspace(theta_range[0], theta_range[1], n_t + 1)
    settings = {
        **sources,
        "nnet_normalization": nnet_normalization,
        "input_scale": list(input_scale) if input_scale else None,
        "coeffs": list(coeffs) if net.n_outputs == 1 else None,
        "image_scale": image_scale if generator else None,
        "image_shift": image_shift if generator else None,
        "latent_bound": latent_bound,
        "grid": [n_p, n_t],
        "p_range": list(p_range),
        "theta_range": list(theta_range),
        **{k: v for k, v in search.key_fields().items() if k != "batch_size"},
        "splits_per_round": search.splits_per_round,
        "bounds_version": BOUNDS_VERSION,
    }
    settings_hash = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()
    shape = (n_p, n_t)
    state = _resume(out, settings_hash, shape) or {
        "phi_min": np.full(shape, np.nan),
        "phi_max": np.full(shape, np.nan),
        "gap_min": np.full(shape, np.nan),
        "gap_max": np.full(shape, np.nan),
        "converged": np.zeros(shape, dtype=bool),
        "n_splits_min": np.zeros(shape),
        "n_splits_max": np.zeros(shape),
    }
    sp, st = parse_cells(cells, n_p, n_t)
    wanted = np.zeros(shape, dtype=bool)
    wanted[sp, st] = True
    todo = np.argwhere(wanted & ~np.isfinite(state["phi_min"]))
    if chunk is None:  # from the selection, not the cells left: a resumed run keeps the chunk size
        chunk = max(1, min(256, -(-int(wanted.sum()) // 8)))
    skipped = int(wanted.sum()) - len(todo)

    grid_ = Grid(p_edges, t_edges)

    def save():
        settings_json = json.dumps(settings, sort_keys=True)
        _write_atomic(out, bounds_arrays(grid_, state, settings=settings_json, settings_hash=settings_hash))

    save()
    click.echo(
        f"verigan bounds: {len(todo)} cells to compute ({skipped} already in {out}), "
        f"tol {search.tol:g}, max {search.max_splits} splits per bound",
        err=True,
    )
    if len(todo):
        lo = np.stack([p_edges[todo[:, 0]], t_edges[todo[:, 1]]], axis=1)
        hi = np.stack([p_edges[todo[:, 0] + 1], t_edges[todo[:, 1] + 1]], axis=1)
        last_save = [time.monotonic()]
        start = time.monotonic()
        with progress_bar() as bar:
            task = bar.add_task("cells", total=len(todo))

            def progress(which, part):
                ip, it = todo[which, 0], todo[which, 1]
                state["phi_min"][ip, it] = part.phi_min
                state["phi_max"][ip, it] = part.phi_max
                state["gap_min"][ip, it] = part.gap_min
                state["gap_max"][ip, it] = part.gap_max
                state["converged"][ip, it] = part.converged
                state["n_splits_min"][ip, it] = part.n_splits[:, 0]
                state["n_splits_max"][ip, it] = part.n_splits[:, 1]
                bar.advance(task, len(which))
                if time.monotonic() - last_save[0] > 2.0:
                    save()
                    last_save[0] = time.monotonic()

            try:
                if ray_address is None:
                    control_bounds(
                        net, lo, hi, search, latent_bound=latent_bound, progress=progress, workers=workers,
                        chunk=chunk,
                    )  # fmt: skip
                else:
                    _on_ray(net, lo, hi, search, latent_bound, chunk, ray_address, progress)
            finally:
                save()  # an interrupted run keeps every cell finished so far
        elapsed = time.monotonic() - start
        click.echo(f"computed {len(todo)} cells in {elapsed:.1f} s ({len(todo) / elapsed:.2f} cells/s)", err=True)
    done = wanted & np.isfinite(state["phi_min"])
    conv = state["converged"][done]
    gaps = np.concatenate([state["gap_min"][done], state["gap_max"][done]])
    click.echo(
        f"wrote {out}: {int(done.sum())} cells, both bounds converged in {conv.mean():.1%}"
        if done.any()
        else f"wrote {out}"
    )
    if done.any():
        click.echo(f"gap (deg): median {np.median(gaps):.2e}, max {gaps.max():.3g}")
