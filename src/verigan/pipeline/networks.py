"""The networks of a problem, loaded and chained: the generator, the controller and the control network
(z1, z2, s1, s2) -> φ that the control bounds bound, with the sha256 of every file read."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from verigan._errors import InputError, ProblemError, VeriganError
from verigan.networks.network import Network
from verigan.pipeline.problem import NetworkSource, Problem, network_format


@dataclass(frozen=True, eq=False)
class Networks:
    """The loaded networks of a problem.

    Attributes:
        control: (z1, z2, s1, s2) -> φ (degrees), one output: what the control bounds bound.
        generator: (z1, z2, s1, s2) -> image as the controller sees it (image_scale · G + shift), or None.
        controller: image -> outputs (p̂, θ̂), or None.
        sources: name -> {"file", "sha256"} of every file read.
        outputs: the outputs the control law reads (of the full network or the controller).
    """

    control: Network
    generator: Network | None
    controller: Network | None
    sources: dict
    outputs: int


def read_network(source: NetworkSource) -> Network:
    """One network: the shipped ``embedded:NAME`` (read with its own conventions), or a file by extension (.nnet
    with the source's conventions, .onnx, .pt), its inputs divided by ``input_scale`` when given. The one reader
    of network files by name (`load_networks` and the command line)."""
    from verigan.networks import embedded
    from verigan.networks.nnet import load_nnet, scale_inputs

    if source.embedded:
        return embedded.load_embedded(source.file)
    path = Path(source.file)
    fmt = network_format(path)
    if fmt == ".nnet":
        return load_nnet(path, normalization=source.nnet_normalization, input_scale=source.input_scale)
    if fmt == ".onnx":
        from verigan.networks.onnx import load_onnx

        net = load_onnx(path)
    else:
        from verigan.networks.torch import load_pt

        net = load_pt(path)
    return net if source.input_scale is None else scale_inputs(net, source.input_scale, source=path)


def _load(source: NetworkSource | None, problem: Problem, key: str) -> tuple[Network, dict]:
    """One network of the problem, with its provenance; errors name the configuration and the key."""
    from verigan.networks.embedded import GENERATOR_KINDS

    if source is None:
        raise ProblemError(f"{problem.source}: no {key} (give network, or generator and controller)")
    if source.embedded:
        name = source.file.split(":", 1)[1]
        filename = "controller.nnet" if name == "controller" else f"generator_{name}.nnet"
        path = resources.files("verigan") / "data" / "models" / filename
        if name in ("controller", *GENERATOR_KINDS) and not path.is_file():
            raise InputError(
                f"verigan/data/models/{filename}: the shipped networks are missing from this installation",
                hint="they are trained by `verigan train` and shipped with verigan; until then run a "
                "problem of your own: `verigan run examples/taxi.toml`",
            )
    else:
        path = Path(source.file)
    try:
        net = read_network(source)
    except VeriganError as e:
        raise ProblemError(f"{problem.source}: {key}: {e}", hint=e.hint) from None
    return net, {
        "file": source.file if source.embedded else str(path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }


def fold_control_law(net: Network, coeffs) -> Network:
    """The control network (z1, z2, s1, s2) -> φ: the control law φ = coeffs · outputs folded into the last
    layer of ``net``. The one place the law is composed (`load_networks`, ``verigan bounds`` and ``reach``)."""
    return net.then_affine(np.asarray(coeffs, dtype=np.float64)[None, :])


def load_networks(problem: Problem, *, one_output_is_phi: bool = False) -> Networks:
    """Load and chain the problem's networks, checking that their dimensions fit.

    ``one_output_is_phi``: the command line's rule, a network (or composition) with one output is φ itself
    whatever ``coeffs`` says (``--coeffs`` is the law of two outputs); otherwise that takes ``coeffs = ()``.

    Raises:
        ProblemError: a network that does not load, a generator that does not take (z1, z2, s1, s2), a
            generator whose image size is not the controller's input, or coefficients that do not match the
            outputs (the message names the configuration file and the key).
    """
    from verigan.networks.compose import compose

    where = problem.source
    coeffs = np.asarray(problem.coeffs, dtype=np.float64)
    sources = {}
    if problem.network is not None:
        full, sources["network"] = _load(problem.network, problem, "network")
        first, generator, controller = full, None, None
        outputs, out_key = full, "network"
    else:
        g, sources["generator"] = _load(problem.generator, problem, "generator")
        c, sources["controller"] = _load(problem.controller, problem, "controller")
        first, outputs, out_key = g, c, "controller"
        if g.n_outputs != c.n_inputs:
            raise ProblemError(
                f"{where}: generator gives {g.n_outputs} pixels but controller takes {c.n_inputs} inputs"
            )
        n = g.n_outputs
        generator = g.then_affine(problem.image_scale * np.eye(n), np.full(n, problem.image_shift))
        controller = c
        full = compose(
            g,
            c,
            image_scale=problem.image_scale,
            image_shift=problem.image_shift,
            names=("generator", "controller"),
        )
    key = "network" if problem.network is not None else "generator"
    if first.n_inputs != 4:
        raise ProblemError(
            f"{where}: {key} takes {first.n_inputs} inputs; expected 4: latent (z1, z2) then the state "
            f"({', '.join(problem.state_names)})"
        )
    if outputs.n_outputs == coeffs.size:
        control = fold_control_law(full, coeffs)
    elif outputs.n_outputs == 1 and (one_output_is_phi or (problem.network is not None and problem.coeffs == ())):
        control = full
    elif one_output_is_phi:
        raise ProblemError(
            f"{where}: {out_key} has {outputs.n_outputs} outputs, expected {coeffs.size} (one per coefficient of "
            "the control law) or 1 (φ)"
        )
    else:
        raise ProblemError(
            f"{where}: coeffs has {coeffs.size} coefficients but {out_key} has {outputs.n_outputs} outputs "
            "(φ = coeffs · outputs; give coeffs = [] for a network whose one output is φ)"
        )
    if controller is not None and controller.n_outputs != 2:
        controller = None  # the simulations need (p̂, θ̂); the verification does not
    return Networks(control, generator, controller, sources, outputs.n_outputs)
