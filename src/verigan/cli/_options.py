"""Options shared by several commands (network conventions), so that each is spelled one way."""

from __future__ import annotations

from pathlib import Path

import click

from verigan._errors import InputError
from verigan._parallel import available_cores


def require_finite(**options) -> None:
    """One error line naming the first option (``latent_bound`` for ``--latent-bound``) whose numbers are not
    all finite."""
    import numpy as np

    for name, value in options.items():
        values = np.atleast_1d(np.asarray(value, dtype=np.float64))
        if not np.isfinite(values).all():
            raise InputError(f"--{name.replace('_', '-')} {' '.join(f'{v:g}' for v in values)}: must be finite")


def write_npz(out: Path, arrays: dict) -> None:
    """``np.savez`` to ``--out`` (its folder created); one error line if it cannot be written."""
    import numpy as np

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, **arrays)
    except OSError as e:
        raise InputError(f"--out {out}: cannot write ({e.strerror})") from None


def write_npy(path: Path, array, option: str = "--out") -> None:
    """``np.save`` to exactly ``path`` (np.save would append .npy to another name); one error line if it
    cannot be written."""
    import numpy as np

    try:
        with open(path, "wb") as f:
            np.save(f, array)
    except OSError as e:
        raise InputError(f"{option} {path}: cannot write ({e.strerror})") from None


def workers_option(help: str):
    """``--workers N`` for a command, by default the cores this process may use (`available_cores`): the
    results of every command are the same for any number of workers."""
    return click.option(
        "--workers",
        type=click.IntRange(min=1),
        default=available_cores,
        show_default=f"the cores this process may use, {available_cores()} here",
        help=help,
    )


def network_conventions(f):
    """Add ``--nnet-normalization apply|ignore`` and ``--input-scale S1 ... Sn`` to a command."""
    f = click.option(
        "--input-scale",
        "input_scale",
        default=None,
        callback=_parse_numbers,
        metavar="S1 ... Sn",
        help="Divide physical inputs by these before the network, one per input "
        "(the published files: 1 1 6.366468343804353 17.248858791583547).",
    )(f)
    f = click.option(
        "--nnet-normalization",
        type=click.Choice(["apply", "ignore"]),
        default="apply",
        show_default=True,
        help="apply: standard NNet semantics (clip, normalise). ignore: weights and biases only "
        "(NeuralVerification.jl; how the paper read the published files).",
    )(f)
    return f


VARIADIC_OPTIONS = ("--input-scale", "--generator-input-scale")
"""Options that take every following number (``--input-scale 1 1 6.4 17.2``); `join_variadic` packs them."""


def join_variadic(argv: list[str]) -> list[str]:
    """Pack ``--opt v1 v2 ...`` into ``--opt=v1,v2,...`` for the options in `VARIADIC_OPTIONS`."""
    out, i = [], 0
    while i < len(argv):
        token = argv[i]
        if token in VARIADIC_OPTIONS:
            values = []
            i += 1
            while i < len(argv) and _is_number(argv[i]):
                values.append(argv[i])
                i += 1
            out.append(f"{token}={','.join(values)}")
            continue
        out.append(token)
        i += 1
    return out


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _parse_numbers(ctx, param, value):
    if value is None:
        return None
    try:
        numbers = tuple(float(v) for v in value.replace(",", " ").split())
    except ValueError:
        raise click.BadParameter(f"expected numbers, got {value!r}") from None
    if not numbers:
        raise click.BadParameter("needs one number per network input after it, e.g. --input-scale 1 1 6.37 17.25")
    return numbers


def load_network(path, nnet_normalization="apply", input_scale=None):
    """Load a network by extension (.nnet, .onnx, .pt) with the CLI's conventions; warn on the Flux trap."""
    from verigan.networks import nnet

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".nnet":
        if nnet_normalization == "apply" and any("Flux" in c for c in nnet.read_header_comments(path)):
            click.echo(
                f"note: {path} was written by the Flux converter; the paper read such files with "
                "--nnet-normalization ignore --input-scale 1 1 6.366468343804353 17.248858791583547",
                err=True,
            )
        return nnet.load_nnet(path, normalization=nnet_normalization, input_scale=input_scale)
    if suffix == ".onnx":
        from verigan.networks import onnx as onnx_io

        net = onnx_io.load_onnx(path)
    elif suffix in (".pt", ".pth"):
        from verigan.networks import torch as torch_io

        net = torch_io.load_pt(path)
    else:
        raise InputError(f"{path}: unknown network format {suffix!r} (expected .nnet, .onnx or .pt)")
    if input_scale is not None:
        net = nnet.scale_inputs(net, input_scale, source=path)
    return net


def progress_bar():
    """The one progress display of the CLI (rich): description, bar, done/total, elapsed, remaining."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    )
