"""``verigan dataset``: render a training dataset of runway observations (the paper's sampling) to HDF5."""

from __future__ import annotations

import hashlib
from pathlib import Path

import click

from verigan.cli.render import progress_bar, read_params


@click.command()
@click.option("--n", "n", type=click.IntRange(min=1), default=10000, show_default=True, help="Number of states.")
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the states and the nuisance variation.",
)
@click.option(
    "--downtrack",
    nargs=2,
    type=float,
    default=(322.0, 522.0),
    show_default=True,
    metavar="LOW HIGH",
    help="Downtrack range, metres (the paper's clean stretch by default).",
)
@click.option(
    "--p-range",
    "p_range",
    nargs=2,
    type=float,
    default=(-11.0, 11.0),
    show_default=True,
    metavar="LOW HIGH",
    help="Crosstrack range, metres.",
)
@click.option(
    "--theta-range",
    "theta_range",
    nargs=2,
    type=float,
    default=(-30.0, 30.0),
    show_default=True,
    metavar="LOW HIGH",
    help="Heading range, degrees.",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Renderer parameters (JSON); default: the calibrated ones shipped with verigan.",
)
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="HDF5 file to write.")
def cli(n, seed, downtrack, p_range, theta_range, params_path, out):
    """Render a dataset: p ~ U[p-range], θ ~ U[theta-range], downtrack ~ U[downtrack] → X_train, y_train."""
    import numpy as np

    from verigan.observations import datasets, render

    params = read_params(params_path)
    root = np.random.SeedSequence(seed)
    state_seed, render_seed = root.spawn(2)
    states = datasets.sample_states(
        n,
        np.random.default_rng(state_seed),
        downtrack=tuple(downtrack),
        p=tuple(p_range),
        theta=tuple(theta_range),
    )
    with progress_bar(n, "rendering") as update:
        images = render.render(states, seed=np.random.default_rng(render_seed), params=params, progress=update)
    sha = (
        render.default_params_sha256() if params_path is None else hashlib.sha256(params_path.read_bytes()).hexdigest()
    )
    datasets.write_h5(out, states, images, renderer_sha256=sha)
    click.echo(f"wrote {out}: X_train {states.shape}, y_train {images.shape}")
