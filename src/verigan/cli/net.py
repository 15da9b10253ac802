"""``verigan net``: inspect, evaluate, convert and compose networks."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import _parse_numbers, flux_note, load_network, network_conventions, network_sha256, write_npy
from verigan.pipeline.networks import read_network
from verigan.pipeline.problem import NetworkSource, network_format


@click.group()
def cli():
    """Inspect, evaluate, convert and compose networks (NNet, ONNX, PyTorch)."""


@cli.command()
@click.argument("file", type=click.Path(path_type=Path))
@network_conventions
def info(file, nnet_normalization, input_scale):
    """Print a network's layer sizes, transforms, domain and sha256."""
    net = load_network(file, nnet_normalization, input_scale)
    digest = network_sha256(file)
    click.echo(f"file        {file}")
    click.echo(f"sha256      {digest}")
    sizes = " -> ".join(str(s) for s in net.layer_sizes)
    click.echo(f"layers      {sizes}  ({len(net.weights)} affine, ReLU between)")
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
    write_npy(out, y)
    click.echo(f"wrote {out} {y.shape}")


def save_network(net, path: Path, dtype: str = "float64") -> None:
    """Write ``net`` in the format named by the extension of ``path`` (.nnet, .onnx, .pt)."""
    fmt = network_format(path)
    if fmt == ".nnet":
        from verigan.networks.nnet import save_nnet

        if net.domain is not None:  # NNet has no infinite bounds; ±float64 max clips no finite input
            big = np.finfo(np.float64).max
            net = net.with_domain(np.maximum(net.domain[0], -big), np.minimum(net.domain[1], big))
        save_nnet(net, path)
    elif fmt == ".onnx":
        from verigan.networks.onnx import save_onnx

        save_onnx(net, path, dtype=dtype)
    else:
        from verigan.networks.torch import save_pt

        save_pt(net, path, dtype=dtype)


_DTYPE_OPTION = click.option(
    "--dtype",
    type=click.Choice(["float64", "float32"]),
    default="float64",
    show_default=True,
    help="Number type of .onnx and .pt output (float64 keeps every weight; onnxruntime runs both).",
)


@cli.command()
@click.argument("source", metavar="IN", type=click.Path(path_type=Path))
@click.argument("target", metavar="OUT", type=click.Path(path_type=Path))
@_DTYPE_OPTION
@network_conventions
def convert(source, target, dtype, nnet_normalization, input_scale):
    """Convert a network between .nnet, .onnx and .pt (format by extension).

    The conventions options say how IN is read; OUT holds that network (transforms, domain included),
    so .nnet -> .onnx (float64) -> .nnet keeps every weight bit-exact. A .pt file is a plain Linear/ReLU
    stack: transforms are folded in and a domain becomes an exact ReLU clip layer.
    """
    network_format(target)
    if target.resolve() == source.resolve():
        raise InputError(f"{target}: is IN itself; give another OUT")
    net = load_network(source, nnet_normalization, input_scale)
    save_network(net, target, dtype)
    click.echo(f"wrote {target}  {' -> '.join(str(s) for s in net.layer_sizes)}")


@cli.command()
@click.option("--generator", required=True, type=click.Path(path_type=Path), help="G(z, s): image generator.")
@click.option("--controller", required=True, type=click.Path(path_type=Path), help="Image controller.")
@click.option(
    "--coeffs",
    nargs=2,
    type=float,
    default=None,
    metavar="C1 C2",
    help="Control law: output C1·out1 + C2·out2 of a two-output controller, e.g. -0.74 -0.44 for the "
    "steering angle φ (degrees), as in `verigan reach`. Without it: the controller's outputs.",
)
@click.option("--image-scale", type=float, default=1.0, show_default=True, help="Controller sees scale*G+shift.")
@click.option("--image-shift", type=float, default=0.0, show_default=True, help="(published: 0.5 and 0.5).")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help=".nnet, .onnx or .pt.")
@click.option(
    "--generator-normalization",
    type=click.Choice(["apply", "ignore"]),
    default="apply",
    show_default=True,
    help="How to read a .nnet generator (as --nnet-normalization).",
)
@click.option(
    "--generator-input-scale",
    default=None,
    callback=_parse_numbers,
    metavar="S1 ... Sn",
    help="Divide the generator's physical inputs by these (published: 1 1 6.366468343804353 17.248858791583547).",
)
@click.option(
    "--controller-normalization",
    type=click.Choice(["apply", "ignore"]),
    default="apply",
    show_default=True,
    help="How to read a .nnet controller (as --nnet-normalization).",
)
@_DTYPE_OPTION
def compose(
    generator,
    controller,
    coeffs,
    image_scale,
    image_shift,
    out,
    generator_normalization,
    generator_input_scale,
    controller_normalization,
    dtype,
):
    """Compose generator, controller and control law into one network from (z, s) to the control.

    The published networks, as the paper used them (reproduces full_mlp_supervised.nnet, then the
    steering law):

    \b
      verigan net compose --generator supervised_mlp.nnet --controller TinyTaxiNet.nnet
        --generator-normalization ignore --generator-input-scale 1 1 6.366468343804353 17.248858791583547
        --controller-normalization ignore --image-scale 0.5 --image-shift 0.5 --coeffs -0.74 -0.44
        --out phi.nnet

    A controller domain (its NNet clip when read with apply) is kept exactly by one extra ReLU layer.
    """
    from verigan.networks.compose import compose as compose_networks

    network_format(out)
    g = _load_part(generator, "generator", generator_normalization, generator_input_scale)
    c = _load_part(controller, "controller", controller_normalization, None)
    net = compose_networks(
        g,
        c,
        coeffs,
        image_scale=image_scale,
        image_shift=image_shift,
        names=(f"generator {generator}", f"controller {controller}"),
    )
    save_network(net, out, dtype)
    click.echo(f"wrote {out}  {' -> '.join(str(s) for s in net.layer_sizes)}")


def _load_part(path: Path, role: str, normalization: str, input_scale):
    """`load_network` for one part of a composition, with the Flux note naming this command's options."""
    scale = " --generator-input-scale 1 1 6.366468343804353 17.248858791583547" if role == "generator" else ""
    flux_note(path, normalization, f"--{role}-normalization ignore{scale}")
    return read_network(NetworkSource(str(path), normalization, input_scale and tuple(input_scale)))


def read_npy(path: Path) -> np.ndarray:
    """Read a numeric .npy file, with one clear error for anything else."""
    try:
        x = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (ValueError, OSError, EOFError) as e:
        raise InputError(f"{path}: not a readable .npy array ({e})") from None
    if not isinstance(x, np.ndarray):  # an .npz archive
        x.close()
        raise InputError(f"{path}: an .npz archive, expected one .npy array")
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise InputError(f"{path}: dtype {x.dtype} is not a real number type")
    return np.asarray(x, dtype=np.float64)
