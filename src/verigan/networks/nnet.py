"""Read and write the NNet text format (sisl, Kyle Julian 2016).

Layout after the ``//`` comment lines: ``numLayers, inputSize, outputSize, maxLayerSize``; the layer sizes;
a flag line; input minimums; input maximums; means (inputs, then one for the outputs); ranges (likewise); then
for each layer its weight rows (one row a line) and its biases (one a line).

Two reading conventions, always explicit:

* ``normalization="apply"`` — standard NNet semantics: inputs clipped to [min, max], normalised
  ``(x - mean) / range``, outputs de-normalised ``y * range + mean`` (one output mean/range for all outputs).
* ``normalization="ignore"`` — weights and biases only, as NeuralVerification.jl reads NNet files. The published
  VerifyGAN files were written by a Flux converter whose header lines the paper's tools never read: read them
  this way, with ``input_scale=(1, 1, 6.366468343804353, 17.248858791583547)`` (`PUBLISHED_INPUT_SCALE`).

``input_scale`` divides physical inputs by these numbers before the network (before any clip).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from verigan._errors import InputError, read_text
from verigan.networks.network import Network

NORMALIZATIONS = ("apply", "ignore")
PUBLISHED_INPUT_SCALE = (1.0, 1.0, 6.366468343804353, 17.248858791583547)
"""Input scale of the published VerifyGAN networks: (z1, z2, p / σ_p, θ / σ_θ), latent inputs raw."""


class _Lines:
    """Data lines of an NNet file, with their line numbers, for messages that point at the place."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.items: list[tuple[int, str]] = []
        self.comments: list[str] = []
        for number, line in enumerate(text.splitlines(), start=1):
            stripped = line.strip()
            if not stripped:
                continue
            if stripped.startswith("//"):
                if not self.items:
                    self.comments.append(stripped[2:].strip())
                continue
            self.items.append((number, stripped))
        self.position = 0

    def error(self, number: int | None, problem: str) -> InputError:
        where = f"{self.path}, line {number}" if number is not None else str(self.path)
        return InputError(f"{where}: {problem}")

    def numbers(self, what: str, count: int | None = None, *, integer: bool = False) -> list:
        if self.position >= len(self.items):
            raise self.error(None, f"file ends before {what} (truncated?)")
        number, line = self.items[self.position]
        self.position += 1
        fields = [f.strip() for f in line.split(",")]
        if fields and fields[-1] == "":
            fields.pop()
        values = []
        for f in fields:
            try:
                v = int(f) if integer else float(f)
            except ValueError:
                kind = "an integer" if integer else "a number"
                raise self.error(number, f"{what}: {f!r} is not {kind}") from None
            if not integer and not math.isfinite(v):
                raise self.error(number, f"{what}: value {f!r} is NaN or infinite")
            values.append(v)
        if count is not None and len(values) != count:
            raise self.error(number, f"{what}: {len(values)} values, header says {count}")
        return values


def read_header_comments(path) -> list[str]:
    """The ``//`` comment lines at the top of an NNet file (e.g. which converter wrote it)."""
    path = Path(path)
    return _Lines(path, read_text(path, "NNet text")).comments


def load_nnet(path, *, normalization: str = "apply", input_scale=None) -> Network:
    """Read an NNet file into a `Network`, validating every count and value.

    Arguments:
        path: the ``.nnet`` file.
        normalization: ``"apply"`` (standard semantics) or ``"ignore"`` (weights and biases only).
        input_scale: optional ``(n_in,)`` divisors applied to physical inputs before the network.

    Returns:
        The network, in float64. Errors name the file, the line and the mismatch.
    """
    path = Path(path)
    if normalization not in NORMALIZATIONS:
        raise InputError(f"normalization must be one of {', '.join(NORMALIZATIONS)}, not {normalization!r}")
    lines = _Lines(path, read_text(path, "NNet text"))
    if not lines.items:
        raise lines.error(None, "no data lines: not an NNet file")
    first = lines.items[0][0]
    head = lines.numbers("header (numLayers, inputSize, outputSize, maxLayerSize)", integer=True)
    if len(head) < 3:
        raise lines.error(first, f"header has {len(head)} values, needs numLayers, inputSize, outputSize")
    n_layers, n_in, n_out = head[:3]
    if n_layers < 1 or n_in < 1 or n_out < 1:
        raise lines.error(first, f"header sizes must be positive, got {head[:3]}")
    sizes_line = lines.items[lines.position][0] if lines.position < len(lines.items) else None
    sizes = lines.numbers("layer sizes", n_layers + 1, integer=True)
    if sizes[0] != n_in or sizes[-1] != n_out or min(sizes) < 1:
        raise lines.error(
            sizes_line, f"layer sizes {sizes} do not start with inputSize {n_in} and end with outputSize {n_out}"
        )
    lines.numbers("flag line")
    mins = lines.numbers("input minimums", n_in)
    maxs = lines.numbers("input maximums", n_in)
    means_line = lines.items[lines.position][0] if lines.position < len(lines.items) else None
    means = lines.numbers("means")
    ranges_line = lines.items[lines.position][0] if lines.position < len(lines.items) else None
    ranges = lines.numbers("ranges")
    weights, biases = [], []
    for k in range(n_layers):
        rows = [lines.numbers(f"layer {k + 1} weight row {r + 1}", sizes[k]) for r in range(sizes[k + 1])]
        bias = [lines.numbers(f"layer {k + 1} bias {r + 1}", 1)[0] for r in range(sizes[k + 1])]
        weights.append(np.array(rows, dtype=np.float64).reshape(sizes[k + 1], sizes[k]))
        biases.append(np.array(bias, dtype=np.float64))
    if lines.position < len(lines.items):
        extra = lines.items[lines.position][0]
        raise lines.error(extra, "data after the last layer's biases: layer sizes do not match the weights")

    kwargs: dict[str, Any] = {}
    if normalization == "apply":
        for name, values, number in (("means", means, means_line), ("ranges", ranges, ranges_line)):
            if len(values) != n_in + 1:
                raise lines.error(
                    number,
                    f"{name}: {len(values)} values, expected {n_in + 1} (inputs, then one for the outputs); "
                    "read the file with normalization ignored if its header is not meant to be applied",
                )
        if any(r == 0 for r in ranges):
            raise lines.error(ranges_line, "ranges: a range of 0 cannot normalise")
        if any(lo > hi for lo, hi in zip(mins, maxs, strict=True)):
            raise lines.error(None, "input minimums exceed input maximums")
        kwargs = dict(
            input_offset=np.array(means[:n_in]),
            input_scale=np.array(ranges[:n_in]),
            output_offset=np.full(n_out, means[n_in]),
            output_scale=np.full(n_out, ranges[n_in]),
            domain=(np.array(mins), np.array(maxs)),
        )
    network = Network(tuple(weights), tuple(biases), **kwargs)
    _check_fused(network, f"{path}: the header's normalisation")
    if input_scale is not None:
        network = scale_inputs(network, input_scale, source=path)
    return network


def _check_fused(network: Network, what: str) -> None:
    """Refuse transforms that overflow float64 when folded into the weights (as the verifier does)."""
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            network.fused()
        except InputError:
            raise InputError(
                f"{what}: folded into the weights, it overflows float64 (a value too small or too large)"
            ) from None


def scale_inputs(network: Network, input_scale, *, source=None) -> Network:
    """The network on physical inputs that are divided by ``input_scale`` before it (``--input-scale``)."""
    s = np.asarray(input_scale, dtype=np.float64).reshape(-1)
    where = f"{source}: " if source is not None else ""
    if s.shape != (network.n_inputs,):
        raise InputError(f"{where}--input-scale has {s.size} values, the network has {network.n_inputs} inputs")
    if not np.all(np.isfinite(s)) or np.any(s == 0):
        raise InputError(f"{where}--input-scale values must be finite and non-zero")
    with np.errstate(over="ignore"):  # a domain bound beyond float64 is unbounded
        domain = None if network.domain is None else (network.domain[0] * s, network.domain[1] * s)
        if domain is not None and np.any(s < 0):
            domain = (np.minimum(*domain), np.maximum(*domain))
        try:
            scaled = Network(
                network.weights,
                network.biases,
                input_offset=network.input_offset * s,
                input_scale=network.input_scale * s,
                output_offset=network.output_offset,
                output_scale=network.output_scale,
                domain=domain,
            )
        except InputError:
            scaled = None
    if scaled is None:
        raise InputError(f"{where}--input-scale: the scaled input transform overflows float64")
    _check_fused(scaled, f"{where}--input-scale")
    return scaled


def _fmt(x: float) -> str:
    return repr(float(x))


def save_nnet(network: Network, path, *, comment: str = "written by verigan") -> None:
    """Write ``network`` as NNet, so that `load_nnet` with ``normalization="apply"`` gives it back exactly.

    The NNet header holds one output mean and range for all outputs and no infinite domain; networks whose
    transforms cannot be written that way are fused first (same function, different weights).
    """
    net = network
    uniform_out = np.all(net.output_offset == net.output_offset[0]) and np.all(net.output_scale == net.output_scale[0])
    if not uniform_out:
        net = net.fused() if net.domain is None else net.fused().with_domain(*net.domain)
    n_in = net.n_inputs
    big = np.finfo(np.float64).max
    if net.domain is None:
        mins, maxs = np.full(n_in, -big), np.full(n_in, big)
    else:
        mins, maxs = np.clip(net.domain[0], -big, big), np.clip(net.domain[1], -big, big)
    sizes = net.layer_sizes
    out = [f"// {line}" for line in comment.splitlines()] or ["//"]
    out.append(f"{len(net.weights)},{n_in},{net.n_outputs},{max(sizes)},")
    out.append(",".join(str(s) for s in sizes) + ",")
    out.append("0,")
    out.append(",".join(_fmt(v) for v in mins) + ",")
    out.append(",".join(_fmt(v) for v in maxs) + ",")
    out.append(",".join(_fmt(v) for v in [*net.input_offset, net.output_offset[0]]) + ",")
    out.append(",".join(_fmt(v) for v in [*net.input_scale, net.output_scale[0]]) + ",")
    for w, b in zip(net.weights, net.biases, strict=True):
        out.extend(",".join(_fmt(v) for v in row) + "," for row in w)
        out.extend(_fmt(v) + "," for v in b)
    try:
        Path(path).write_text("\n".join(out) + "\n")
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e.strerror})") from None
