"""verigan's own trained networks, shipped inside the package (``verigan/data/models``), and their records.

* `embedded_controller` — TinyTaxiNet architecture (128 → 16 → 8 → 8 → 2): an 8×16 image in [0, 1], flattened
  row-major, to (p̂ m, θ̂ deg). Identity header, domain [0, 1]^128.
* `embedded_generator` — the MLP generator (4 → 256×4 → 128), ``"supervised"`` (distilled from the
  conditional DCGAN) or ``"adversarial"``: physical inputs (z1, z2, p m, θ deg); the state scaling
  (1, 1, σ_p, σ_θ) is in the header's ranges (means 0) and read with standard ``apply``
  normalisation, with domain [−1, 1]² × [−11, 11] × [−30, 30]. Output: 128 pixels in the generator's
  [−1, 1]; the controller's image is (g + 1)/2.

Each file has a JSON record (`embedded_record`): the command, seed, data and code version that made it and
the conventions above. No torch needed: the files are NNet text.
"""

from __future__ import annotations

import json
from importlib import resources

from verigan._errors import InputError
from verigan.networks.network import Network
from verigan.networks.nnet import load_nnet

GENERATOR_KINDS = ("supervised", "adversarial")
NAMES = ("controller", "generator_supervised", "generator_adversarial")
PREFIX = "embedded:"
"""``embedded:NAME`` names a shipped network wherever a network file goes: ``embedded:controller``,
``embedded:supervised`` or ``embedded:adversarial`` (the generators)."""


def is_embedded(spec) -> bool:
    """Whether ``spec`` (a path or string) is ``embedded:NAME``."""
    return str(spec).startswith(PREFIX)


def _filename(spec) -> str:
    name = str(spec)[len(PREFIX) :]
    if name == "controller":
        return "controller.nnet"
    if name in GENERATOR_KINDS:
        return f"generator_{name}.nnet"
    shipped = ", ".join(PREFIX + n for n in ("controller", *GENERATOR_KINDS))
    raise InputError(f"{spec}: no such embedded network (shipped: {shipped})")


def load_embedded(spec) -> Network:
    """The shipped network ``embedded:NAME`` (`PREFIX`)."""
    name = str(spec)[len(PREFIX) :]
    _filename(spec)
    return embedded_controller() if name == "controller" else embedded_generator(name)


def embedded_sha256(spec) -> str:
    """The sha256 of the shipped file behind ``embedded:NAME``."""
    import hashlib

    return hashlib.sha256(_resource(_filename(spec)).read_bytes()).hexdigest()


def _resource(filename: str):
    path = resources.files("verigan") / "data" / "models" / filename
    if not path.is_file():
        raise InputError(
            f"verigan/data/models/{filename}: not shipped with this installation",
            hint="reinstall verigan, or train your own with `verigan train`",
        )
    return path


def embedded_controller() -> Network:
    """The shipped controller: images (…, 128) in [0, 1] → (p̂ m, θ̂ deg)."""
    with resources.as_file(_resource("controller.nnet")) as path:
        return load_nnet(path, normalization="apply")


def embedded_generator(kind: str = "supervised") -> Network:
    """The shipped MLP generator: (…, 4) inputs (z1, z2, p m, θ deg) → (…, 128) pixels in [−1, 1]."""
    if kind not in GENERATOR_KINDS:
        raise InputError(f"generator kind must be one of {', '.join(GENERATOR_KINDS)}, not {kind!r}")
    with resources.as_file(_resource(f"generator_{kind}.nnet")) as path:
        return load_nnet(path, normalization="apply")


def embedded_record(name: str) -> dict:
    """The provenance record of a shipped network: ``"controller"``, ``"generator_supervised"`` or
    ``"generator_adversarial"`` (command, seed, data sha256, code version, conventions, results)."""
    if name not in NAMES:
        raise InputError(f"embedded network name must be one of {', '.join(NAMES)}, not {name!r}")
    return json.loads(_resource(f"{name}.json").read_text())
