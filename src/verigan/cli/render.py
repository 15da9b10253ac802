"""``verigan render``: render 8×16 observations for the states of a CSV file (columns p, theta, downtrack)."""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

import click

from verigan._errors import InputError, read_text
from verigan.cli._options import write_npy


def read_params(path: Path | None):
    """Renderer parameters from a JSON file, or the calibrated defaults when ``path`` is None."""
    from verigan.observations import render

    if path is None:
        return render.default_params()
    text = read_text(path, "JSON text")
    try:
        values = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not a readable JSON file ({e})") from None
    if not isinstance(values, dict):
        raise InputError(f"{path}: expected a JSON object of renderer parameters")
    return render.RendererParams.from_dict(values, source=str(path))


@contextlib.contextmanager
def progress_bar(total: int, label: str):
    """A click progress bar on stderr; yields the core's ``progress(done, total)`` callback."""
    with click.progressbar(length=total, label=label, file=sys.stderr) as bar:
        shown = [0]

        def update(done, _total):
            bar.update(done - shown[0])
            shown[0] = done

        yield update


@click.command()
@click.option(
    "--states",
    "states_path",
    required=True,
    type=click.Path(path_type=Path),
    help="CSV with header columns p,theta,downtrack (m, degrees, m).",
)
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Where to write (N, 8, 16) .npy.")
@click.option(
    "--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the nuisance variation."
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Renderer parameters (JSON); default: the calibrated ones shipped with verigan.",
)
@click.option(
    "--capture",
    "capture_out",
    type=click.Path(path_type=Path),
    default=None,
    help="Also write the full 360x200 grayscale captures, (N, 200, 360) uint8 .npy.",
)
def cli(states_path, out, seed, params_path, capture_out):
    """Render TinyTaxiNet observations (N, 8, 16) float32 for the states of a CSV file."""
    from verigan.observations import datasets, render

    for option, path in (("--out", out), ("--capture", capture_out)):
        if path is not None and (path.is_dir() or not path.parent.is_dir()):
            why = "Is a directory" if path.is_dir() else f"no folder {path.parent}"
            raise InputError(f"{option} {path}: cannot write ({why})")
    states = datasets.read_states_csv(states_path)
    if states.shape[0] == 0:
        raise InputError(f"{states_path}: no states (only a header?)")
    params = read_params(params_path)
    with progress_bar(states.shape[0], "rendering") as update:
        images = render.render(states, seed=seed, params=params, progress=update)
    write_npy(out, images, "--out")
    click.echo(f"wrote {out} {images.shape}")
    if capture_out is not None:
        write_npy(capture_out, render.render_capture(states, seed=seed, params=params), "--capture")
        click.echo(f"wrote {capture_out}")
