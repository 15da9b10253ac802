"""``verigan net``: inspect, evaluate, convert and compose networks."""

from __future__ import annotations

import hashlib
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import load_network, network_conventions


@click.group()
def cli():
    """Inspect, evaluate, convert and compose networks (NNet, ONNX, PyTorch)."""


@cli.command()
@click.argument("file", type=click.Path(path_type=Path))
@network_conventions
def info(file, nnet_normalization, input_scale):
    """Print a network's layer sizes, transforms, domain and sha256."""
    net = load_network(file, nnet_normalization, input_scale)
    digest = hashlib.sha256(file.read_bytes()).hexdigest()
    click.echo(f"file        {file}")
    click.echo(f"sha256      {digest}")
    click.echo(f"layers      {' -> '.join(str(s) for s in net.layer_sizes)}  ({len(net.weights)} affine, ReLU between)")
    click.echo(f"parameters  {sum(w.size + b.size for w, b in zip(net.weights, net.biases, strict=True))}")
    click.echo(f"input       offset {_short(net.input_offset)}  scale {_short(net.input_scale)}")
    click.echo(f"output      offset {_short(net.output_offset)}  scale {_short(net.output_scale)}")
    if net.domain is None:
        click.echo("domain      unbounded")
    else:
        click.echo(f"domain      lower {_short(net.domain[0])}  upper {_short(net.domain[1])}")


def _short(v: np.ndarray) -> str:
    if np.all(v == v[0]):
        return f"all {v[0]:g}"
    if v.size <= 6:
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return "[" + ", ".join(f"{x:g}" for x in v[:4]) + f", ... ({v.size})]"


@cli.command(name="eval")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--inputs", "inputs", required=True, type=click.Path(path_type=Path), help="(N, n_in) .npy array.")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Where to write (N, n_out) .npy.")
@click.option("--dtype", type=click.Choice(["float64", "float32"]), default="float64", show_default=True)
@network_conventions
def eval_(file, inputs, out, dtype, nnet_normalization, input_scale):
    """Evaluate a network on a batch of inputs; images may be given as (N, 8, 16)."""
    net = load_network(file, nnet_normalization, input_scale)
    x = read_npy(inputs)
    if x.ndim > 2:
        x = x.reshape(x.shape[0], -1)
    if x.ndim != 2 or x.shape[1] != net.n_inputs:
        raise InputError(f"{inputs}: shape {x.shape}, but {file} takes (N, {net.n_inputs}) inputs")
    if not np.isfinite(x).all():
        raise InputError(f"{inputs}: contains NaN or infinite values")
    y = net.evaluate(x, dtype=np.dtype(dtype))
    np.save(out, y)
    click.echo(f"wrote {out} {y.shape}")


def read_npy(path: Path) -> np.ndarray:
    """Read a numeric .npy file, with one clear error for anything else."""
    try:
        x = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (ValueError, OSError) as e:
        raise InputError(f"{path}: not a readable .npy array ({e})") from None
    if not np.issubdtype(x.dtype, np.number):
        raise InputError(f"{path}: dtype {x.dtype} is not numeric")
    return np.asarray(x, dtype=np.float64)
