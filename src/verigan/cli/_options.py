"""Options shared by several commands (network conventions), so that each is spelled one way."""

from __future__ import annotations

import dataclasses
import functools
import math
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


def grid_option(default=None, type=int, help: str | None = "Cells per state axis."):
    """``--grid N_P N_THETA``: the cells per state axis (``default`` shown when given)."""
    return click.option(
        "--grid", nargs=2, type=type, default=default, show_default=default is not None, metavar="N_P N_THETA",
        help=help,
    )  # fmt: skip


def _pair(name: str, default, help: str):
    return click.option(name, nargs=2, type=float, default=default, show_default=True, metavar="LO HI", help=help)


def state_box_options(f):
    """``--p-range LO HI`` and ``--theta-range LO HI``: the state box the grid covers (the taxi problem's)."""
    from verigan.pipeline.problem import embedded_problem

    lo, hi = embedded_problem().state_lower, embedded_problem().state_upper
    f = _pair("--theta-range", (lo[1], hi[1]), "Heading error θ covered by the grid (degrees).")(f)
    return _pair("--p-range", (lo[0], hi[0]), "Crosstrack error p covered by the grid (m).")(f)


def initial_region_options(f):
    """``--init-p LO HI`` and ``--init-theta LO HI``: the P2 initial region (the taxi problem's)."""
    from verigan.pipeline.problem import embedded_problem

    lo, hi = embedded_problem().initial_lower, embedded_problem().initial_upper
    f = _pair("--init-theta", (lo[1], hi[1]), "P2 initial region, heading error θ (degrees).")(f)
    return _pair("--init-p", (lo[0], hi[0]), "P2 initial region, crosstrack error p (m).")(f)


def flags_problem(command: str, networks: dict, nnet_normalization, input_scale, *, p_range, theta_range, search,
                  settings: dict | None = None, **fields):  # fmt: skip
    """The taxi problem a command's flags describe: the networks given (key -> path, read with the conventions
    flags; the controller without ``--input-scale``), the state box ``p_range`` × ``theta_range``, the search
    and other ``settings``; ``fields`` replace the rest. Its source names the command and its networks."""
    from verigan.pipeline.problem import NetworkSource, embedded_problem

    taxi, given = embedded_problem(), {k: v for k, v in networks.items() if v is not None}
    scale = input_scale and tuple(input_scale)

    def source(key):
        path, scaled = networks.get(key), key != "controller"
        return None if path is None else NetworkSource(str(path), nnet_normalization, scale if scaled else None)

    return dataclasses.replace(
        taxi, source=" ".join([command, *(f"--{k} {v}" for k, v in given.items())]), name=command,
        network=source("network"), generator=source("generator"), controller=source("controller"),
        state_lower=(p_range[0], theta_range[0]), state_upper=(p_range[1], theta_range[1]),
        settings=dataclasses.replace(taxi.settings, search=search, **(settings or {})), **fields,
    )  # fmt: skip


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
    """`verigan.pipeline.networks.read_network`: a network by extension (.nnet, .onnx, .pt) with the CLI's
    conventions, or the shipped one for ``embedded:NAME``; warn on the Flux trap (`flux_note`)."""
    from verigan.pipeline.networks import NetworkSource, read_network

    flux_note(path, nnet_normalization)
    return read_network(NetworkSource(str(path), nnet_normalization, input_scale and tuple(input_scale)))


def flux_note(path, nnet_normalization: str, options: str = "") -> None:
    """A note on stderr when an .nnet file written by the Flux converter is read with standard semantics (the
    paper read such files otherwise); ``options``: how this command says so, if not the usual flags."""
    from verigan.networks import embedded, nnet

    path = Path(path)
    if embedded.is_embedded(path) or path.suffix.lower() != ".nnet" or nnet_normalization != "apply":
        return
    if any("Flux" in c for c in nnet.read_header_comments(path)):
        options = options or "--nnet-normalization ignore --input-scale 1 1 6.366468343804353 17.248858791583547"
        click.echo(
            f"note: {path} was written by the Flux converter; the paper read such files with {options}", err=True
        )


def network_sha256(path) -> str:
    """The sha256 of a network file, or of the shipped file behind ``embedded:NAME``."""
    import hashlib

    from verigan.networks import embedded

    if embedded.is_embedded(path):
        return embedded.embedded_sha256(path)
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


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


SEARCH_HELP = {
    "tol": "Absolute gap (degrees) at which a bound's search stops.",
    "max_splits": "Branch-and-bound bisections per bound.",
    "branching": "Input to bisect: most relaxation error and smear together, most relaxation error, largest smear, "
    "or widest.",
    "alpha_steps": "Optimisation steps on the backward pass's lower slopes per sub-box (α-CROWN; 0: CROWN).",
    "batch_size": "Sub-boxes per bound call.",
    "max_active": "Bounds whose searches are in flight at once.",
    "splits_per_round": "Sub-boxes each bound's search bisects per round (1: best-first).",
}
"""The command-line help of each `verigan.optimize.Search` field (``--tol`` for ``tol``)."""


def search_options(defaults=None):
    """One option per `verigan.optimize.Search` field (``--tol``, ``--max-splits``, ``--branching``, ...), handed
    to the command whole: as ``search``, a `Search` over ``defaults`` (validated here: a bad value is one line
    naming the option), or, without ``defaults``, as ``search_changes``, the fields given (for a command whose
    defaults come from elsewhere, e.g. a problem file)."""
    import dataclasses

    from verigan.optimize.search import BRANCHING, Search

    fields = dataclasses.fields(Search)

    def decorate(command):
        @functools.wraps(command)
        def wrapper(*args, **kwargs):
            given = {f.name: kwargs.pop(f.name) for f in fields}
            if defaults is None:
                kwargs["search_changes"] = {k: v for k, v in given.items() if v is not None}
            else:
                kwargs["search"] = make_search(defaults, given)
            return command(*args, **kwargs)

        for f in reversed(fields):
            default = None if defaults is None else getattr(defaults, f.name)
            kind = click.Choice(BRANCHING) if f.name == "branching" else (float if f.name == "tol" else int)
            wrapper = click.option(
                f"--{f.name.replace('_', '-')}",
                type=kind,
                default=default,
                show_default=defaults is not None and default is not None,
                help=SEARCH_HELP[f.name],
            )(wrapper)
        return wrapper

    return decorate


def make_search(base, changes: dict):
    """``base`` (a `verigan.optimize.Search`) with ``changes`` by field name; a value out of range is one error
    line naming its option (``--tol 0: must be positive and finite``)."""
    from verigan.optimize.search import SearchError

    try:
        return base.replace(**changes)
    except SearchError as e:
        v = e.value
        what = "must be finite" if isinstance(v, float) and not math.isfinite(v) else e.what
        shown = f"{v:g}" if isinstance(v, float) else str(v)
        raise InputError(f"--{e.field.replace('_', '-')} {shown}: {what}") from None
