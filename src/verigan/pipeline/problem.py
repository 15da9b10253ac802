"""A verification problem as a frozen `Problem`: networks, state grid, latent box, control law, P1/P2 sets,
dynamics and run settings; built from a TOML file (`load_problem`) or the embedded taxi default
(`embedded_problem`). This is the one reader of the configuration format.

The TOML file (paths relative to the file; every key optional unless said)::

    name = "my taxi"
    generator = "gen.nnet"              # or a table {file, nnet_normalization, input_scale}
    controller = "ctrl.onnx"            #   "embedded:supervised" / "embedded:controller" name shipped ones
    # network = "full.nnet"             # instead of generator + controller: (z1, z2, s1, s2) -> outputs
    image_scale = 0.5                   # the controller sees image_scale · G + image_shift
    image_shift = 0.5
    coeffs = [-0.74, -0.44]             # φ = c · outputs (degrees); [] or [1.0] for a one-output network
    latent_bound = 0.8                  # latent box [-b, b]²
    dynamics = "taxi"                   # or "module:function" or "path/to/file.py:function"

    [state]
    names = ["p", "theta"]
    lower = [-11.0, -30.0]
    upper = [11.0, 30.0]
    grid = [32, 32]

    [failure]                           # P1: a cell not inside this box fails
    safe_lower = [-10.0, -inf]
    safe_upper = [10.0, inf]

    [initial]                           # P2: the initial region and the step budget
    lower = [-10.0, -10.0]
    upper = [10.0, 10.0]
    max_steps = 50

    [reach]                             # how P1/P2 are computed (`ReachSettings`)
    method = "paper"                    # "paper", "subcell" or "unrolled" (verigan.reach.multistep)
    steps_per_edge = 1                  # unrolled: control steps per graph edge (2 when not given)
    budget = inf                        # seconds of sub-cell refinement
    max_level = 2                       # finest sub-cells: 2^max_level per side
    graph_level = 2                     # subcell/unrolled: graph nodes are sub-cells, 2^L per side (absent: auto)
    pieces = [2, 8]                     # subcell/unrolled: each step taken in (heading, steering) pieces
    sets_level = 3                      # subcell/unrolled: P2's sets also on sub-cells 2^L per side (absent: none)

    [settings]                          # how hard to try (`Settings`); overridable from the command line
    tol = 0.01
    max_splits = 250
    chunk_size = 64
    recall_images = 500

A user dynamics function has the signature ``successor_boxes(state_lower (C, 2), state_upper (C, 2),
phi_min (C,), phi_max (C,)) -> (lower (C, 2), upper (C, 2))``: a box containing every state one control
step after any state of the cell under any steering in [φ_min, φ_max] (degrees). Its soundness is the
user's claim; verigan checks only shapes and order.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import math
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from verigan._errors import InputError, ProblemError
from verigan.optimize.search import Search, SearchError
from verigan.reach.cells import RUNWAY_SAFE_LOWER, RUNWAY_SAFE_UPPER
from verigan.reach.dynamics import PAPER_COEFFS as PAPER_COEFFS
from verigan.recall.distance import RECALL_SEARCH

EMBEDDED = "embedded:"
TAXI = "taxi"
MAX_GRID = 4096
"""Most cells per side of a state grid (4096² cells already take days to bound)."""


@dataclass(frozen=True)
class NetworkSource:
    """Where a network comes from: a file (.nnet/.onnx/.pt) or ``embedded:<name>``, and how to read it."""

    file: str
    nnet_normalization: str = "apply"
    input_scale: tuple[float, ...] | None = None

    @property
    def embedded(self) -> bool:
        return self.file.startswith(EMBEDDED)


FORMATS = (".nnet", ".onnx", ".pt", ".pth")
"""The network file formats, by extension (.pth is .pt)."""


def network_format(path) -> str:
    """The format of a network file by its extension: ".nnet", ".onnx" or ".pt"; one error line for any other."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: unknown network format {suffix!r} (expected .nnet, .onnx or .pt)")
    return ".pt" if suffix == ".pth" else suffix


@dataclass(frozen=True)
class Settings:
    """How hard the run tries (not what it verifies): B&B budget per bound, chunking, recall, simulation.

    ``search`` is the branch and bound of every control bound (the TOML file and the command line give its
    fields at the top level of ``[settings]``: ``tol``, ``max_splits``, ...; ``settings.tol`` reads them).
    ``chunk_size`` cells form one independent `control_bounds` call, stored as one unit: results never depend
    on what else ran, so resumed, parallel and serial runs agree exactly. ``recall_search`` is the branch and
    bound of the recall stage's certified distances (``[settings]`` gives its fields as `RECALL_ALIASES`:
    ``recall_tol``, ``recall_max_splits``).
    """

    search: Search = Search(tol=0.01, max_splits=250)
    chunk_size: int = 64
    grid_exit: str = "clamp"
    recall_images: int = 500
    recall_search: Search = RECALL_SEARCH.replace(tol=0.01, max_splits=60)
    recall_chunk: int = 50
    r_max: float = 1.0
    simulate: bool = True
    seed: int = 8

    def __getattr__(self, name: str):
        """The fields of `search` and `RECALL_ALIASES` read as settings (``settings.tol``,
        ``settings.recall_tol``), as the TOML file writes them."""
        if name in SEARCH_FIELDS:
            return getattr(self.search, name)
        if name in RECALL_ALIASES:
            return getattr(self.recall_search, RECALL_ALIASES[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def flat(self) -> dict:
        """The settings as the TOML ``[settings]`` table writes them: the search fields, then the others (the
        recall search by its aliases)."""
        rest: dict = {}
        for f in dataclasses.fields(self):
            if f.name == "recall_search":
                rest.update({k: getattr(self.recall_search, v) for k, v in RECALL_ALIASES.items()})
            elif f.name != "search":
                rest[f.name] = getattr(self, f.name)
        return {**dataclasses.asdict(self.search), **rest}


SEARCH_FIELDS = tuple(f.name for f in dataclasses.fields(Search))
"""The `Search` fields, given at the top level of ``[settings]``."""

RECALL_ALIASES = {"recall_tol": "tol", "recall_max_splits": "max_splits"}
"""The ``[settings]`` names of `Settings.recall_search`'s fields (the others keep `RECALL_SEARCH`'s values)."""


REACH_METHODS = ("paper", "subcell", "unrolled")


MAX_GRAPH_LEVEL = 3
"""Deepest sub-cell graph: 8 × 8 nodes per cell (the graph grows with 16^level edges per cell)."""
MAX_PIECES = 64
"""Most pieces per dimension of one step."""
MAX_SETS_LEVEL = 4
"""Finest sub-cells P2's sets are propagated on: 16 × 16 per cell (`verigan.reach.multistep.sub_cell_sets`)."""


@dataclass(frozen=True)
class ReachSettings:
    """How the successor graph is built: the paper's, or refined with the network (`verigan.reach.multistep`).

    ``steps_per_edge`` control steps per edge (unrolled only), ``budget`` seconds of refinement after which no
    new batch of cells starts, ``max_level`` the finest sub-cells (2^max_level per side) bounded by the network,
    ``graph_level`` the sub-cells (2^graph_level per side, each with its cell's bounds) that are the graph's nodes
    (None: the finest up to 2 whose edges fit), ``pieces`` the (heading, steering) pieces each step is taken in
    (`verigan.reach.multistep.split_step`), ``batch`` cells refined per round, ``search`` the branch and bound of
    the sub-cells and carried boxes (None: the table's). ``margin`` widens every successor box outward (m,
    degrees; 0 is the paper's rule), for every method. ``sets_level``: P2's sets are also propagated on sub-cells
    2^sets_level per side with the table's bounds and intersected with the graph's
    (`verigan.reach.multistep.sub_cell_sets`; None: the graph's alone).
    """

    method: str = "paper"
    steps_per_edge: int = 1
    budget: float = math.inf
    max_level: int = 2
    graph_level: int | None = None
    pieces: tuple[int, int] = (2, 8)
    batch: int = 256
    margin: float = 0.0
    search: Search | None = None
    sets_level: int | None = None


@dataclass(frozen=True)
class Problem:
    """A closed-loop verification problem over a 2-D state (s1, s2) = e.g. (p m, θ deg).

    Attributes:
        source: the TOML file it came from, or "embedded".
        generator, controller: the image pair, or None when ``network`` is given.
        network: a full network (z1, z2, s1, s2) -> outputs, or None.
        image_scale, image_shift: the controller sees ``image_scale · G + image_shift``.
        coeffs: control law φ = coeffs · outputs (degrees); () for a one-output network (φ itself).
        latent_bound: latent box [-b, b]².
        state_names, state_lower, state_upper, grid: the state box and its grid (n1, n2) of cells.
        safe_lower, safe_upper: (2,) P1: a cell not inside this box is a failure cell.
        initial_lower, initial_upper: (2,) P2 initial region; max_steps: P2 steps.
        dynamics: "taxi" (built in) or "module:function" / "file.py:function".
        settings: `Settings`.
    """

    source: str
    name: str
    generator: NetworkSource | None
    controller: NetworkSource | None
    network: NetworkSource | None
    image_scale: float
    image_shift: float
    coeffs: tuple[float, ...]
    latent_bound: float
    state_names: tuple[str, str]
    state_lower: tuple[float, float]
    state_upper: tuple[float, float]
    grid: tuple[int, int]
    safe_lower: tuple[float, float]
    safe_upper: tuple[float, float]
    initial_lower: tuple[float, float]
    initial_upper: tuple[float, float]
    max_steps: int
    dynamics: str
    settings: Settings
    reach: ReachSettings = ReachSettings()

    @property
    def taxi(self) -> bool:
        return self.dynamics == TAXI

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell edges (n1 + 1,), (n2 + 1,) of the state grid."""
        return (
            np.linspace(self.state_lower[0], self.state_upper[0], self.grid[0] + 1),
            np.linspace(self.state_lower[1], self.state_upper[1], self.grid[1] + 1),
        )

    def to_dict(self) -> dict:
        """Plain JSON-able values (for summary.json and the report); the settings as the TOML file has them."""
        return _plain({**dataclasses.asdict(self), "settings": self.settings.flat()})


def embedded_problem(settings: Settings | None = None) -> Problem:
    """The taxi problem with verigan's shipped controller and supervised generator (the paper's setup)."""
    return Problem(
        source="embedded",
        name="taxi (embedded networks)",
        generator=NetworkSource("embedded:supervised"),
        controller=NetworkSource("embedded:controller"),
        network=None,
        image_scale=0.5,
        image_shift=0.5,
        coeffs=PAPER_COEFFS,
        latent_bound=0.8,
        state_names=("p", "theta"),
        state_lower=(-11.0, -30.0),
        state_upper=(11.0, 30.0),
        grid=(64, 64),
        safe_lower=RUNWAY_SAFE_LOWER,
        safe_upper=RUNWAY_SAFE_UPPER,
        initial_lower=(-10.0, -10.0),
        initial_upper=(10.0, 10.0),
        max_steps=50,
        dynamics=TAXI,
        settings=settings or Settings(),
        reach=EMBEDDED_REACH,
    )


EMBEDDED_REACH = ReachSettings(method="subcell", budget=0.0, sets_level=4)
"""``make run``'s reachability: the sub-cell graph with steps in pieces and P2's sets also on 16 × 16 sub-cells
per cell, no network call beyond the table (seconds on its 64 × 64 grid: bench/README.md; no time budget, so the
run is the same on every machine; the paper's graph is ``--method paper``)."""

_TOP = {
    "name",
    "generator",
    "controller",
    "network",
    "image_scale",
    "image_shift",
    "coeffs",
    "latent_bound",
    "dynamics",
    "state",
    "failure",
    "initial",
    "settings",
    "reach",
}
_TABLES = {
    "state": {"names", "lower", "upper", "grid"},
    "failure": {"safe_lower", "safe_upper"},
    "initial": {"lower", "upper", "max_steps"},
    "reach": {"method", "steps_per_edge", "budget", "max_level", "graph_level", "pieces", "sets_level"},
}
_NETWORK_KEYS = {"file", "nnet_normalization", "input_scale"}


def load_problem(path) -> Problem:
    """Read and validate a TOML problem; every error names the file and the key.

    Raises:
        ProblemError: not readable TOML, an unknown key, a wrong type, a network file missing, a
            generator/controller/control law whose dimensions don't chain, ranges out of order, or a dynamics
            function that cannot be imported.
    """
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"{path}: no such configuration file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ProblemError(f"{path}: not valid TOML ({e})") from None
    c = _Checker(path)
    c.keys("", data, _TOP)
    for table, allowed in _TABLES.items():
        c.keys(table, c.table(data, table), allowed)
    base = embedded_problem()
    state, failure, initial = (c.table(data, t) for t in ("state", "failure", "initial"))
    has_pair = "generator" in data or "controller" in data
    if "network" in data and has_pair:
        raise ProblemError(f"{path}: give either `network` or `generator` and `controller`, not both")
    if "network" in data:
        generator = controller = None
        network = c.network(data, "network")
    else:
        if not has_pair:
            raise ProblemError(f"{path}: needs `network`, or `generator` and `controller`")
        if "generator" not in data or "controller" not in data:
            raise ProblemError(f"{path}: `generator` and `controller` go together")
        generator, controller, network = c.network(data, "generator"), c.network(data, "controller"), None
    coeffs = tuple(c.numbers(data, "coeffs", None, PAPER_COEFFS))
    if not all(math.isfinite(v) for v in coeffs):
        raise ProblemError(f"{path}: coeffs {list(coeffs)} must be finite")
    names = c.strings(state, "state.names", 2, base.state_names)
    lower = c.numbers(state, "state.lower", 2, base.state_lower)
    upper = c.numbers(state, "state.upper", 2, base.state_upper)
    if not all(math.isfinite(v) for v in lower + upper) or not (lower[0] < upper[0] and lower[1] < upper[1]):
        raise ProblemError(f"{path}: state.lower {lower} must be finite and below state.upper {upper}")
    grid = _two(c.integers(state, "state.grid", 2, base.grid))
    if min(grid) < 1 or max(grid) > MAX_GRID:
        raise ProblemError(f"{path}: state.grid {list(grid)} must be positive and at most {MAX_GRID} a side")
    safe_lo = c.numbers(failure, "failure.safe_lower", 2, base.safe_lower)
    safe_hi = c.numbers(failure, "failure.safe_upper", 2, base.safe_upper)
    if not all(a < b for a, b in zip(safe_lo, safe_hi, strict=True)):
        raise ProblemError(f"{path}: failure.safe_lower {safe_lo} must be below failure.safe_upper {safe_hi}")
    init_lo = c.numbers(initial, "initial.lower", 2, base.initial_lower)
    init_hi = c.numbers(initial, "initial.upper", 2, base.initial_upper)
    if not all(a <= b for a, b in zip(init_lo, init_hi, strict=True)):
        raise ProblemError(f"{path}: initial.lower {init_lo} exceeds initial.upper {init_hi}")
    if any(a > u or b < lo for a, b, lo, u in zip(init_lo, init_hi, lower, upper, strict=True)):
        raise ProblemError(
            f"{path}: the initial region [{init_lo}, {init_hi}] lies outside the state box "
            f"state.lower {lower}, state.upper {upper}"
        )
    max_steps = c.integer(initial, "initial.max_steps", base.max_steps)
    if max_steps < 0:
        raise ProblemError(f"{path}: initial.max_steps {max_steps} must be ≥ 0")
    latent_bound = c.number(data, "latent_bound", base.latent_bound)
    if not (latent_bound > 0 and math.isfinite(latent_bound)):
        raise ProblemError(f"{path}: latent_bound {latent_bound} must be positive and finite")
    image_scale = c.number(data, "image_scale", base.image_scale)
    image_shift = c.number(data, "image_shift", base.image_shift)
    for key, value in (("image_scale", image_scale), ("image_shift", image_shift)):
        if not math.isfinite(value):
            raise ProblemError(f"{path}: {key} {value} must be finite")
    dynamics = data.get("dynamics", TAXI)
    if not isinstance(dynamics, str):
        raise ProblemError(f'{path}: dynamics must be a string ("taxi" or "module:function")')
    if dynamics != TAXI:
        dynamics = _resolve_dynamics_spec(path, dynamics)
        load_dynamics(dynamics, source=path)
    name = data.get("name", path.stem)
    if not isinstance(name, str):
        raise ProblemError(f"{path}: name must be a string")
    problem = Problem(
        source=str(path),
        name=name,
        generator=generator,
        controller=controller,
        network=network,
        image_scale=image_scale,
        image_shift=image_shift,
        coeffs=coeffs,
        latent_bound=latent_bound,
        state_names=_two(names),
        state_lower=_two(lower),
        state_upper=_two(upper),
        grid=grid,
        safe_lower=_two(safe_lo),
        safe_upper=_two(safe_hi),
        initial_lower=_two(init_lo),
        initial_upper=_two(init_hi),
        max_steps=max_steps,
        dynamics=dynamics,
        settings=settings_from(path, c.table(data, "settings")),
        reach=_reach_settings(c, c.table(data, "reach"), dynamics),
    )
    return problem


def _reach_settings(c: _Checker, table: dict, dynamics: str) -> ReachSettings:
    method = table.get("method", "paper")
    if method not in REACH_METHODS:
        raise c.fail("reach.method", f"{method!r}: expected one of {', '.join(REACH_METHODS)}")
    if method != "paper" and dynamics != TAXI:
        raise c.fail("reach.method", f"{method!r} needs the taxi dynamics (it carries boxes through its steps)")
    steps = c.integer(table, "reach.steps_per_edge", 2 if method == "unrolled" else 1)
    if steps < 1 or (steps > 1 and method != "unrolled"):
        raise c.fail("reach.steps_per_edge", f'{steps}: must be ≥ 1, and 1 unless method is "unrolled"')
    budget = c.number(table, "reach.budget", math.inf)
    if not budget >= 0:
        raise c.fail("reach.budget", f"{budget}: must be ≥ 0 seconds")
    max_level = c.integer(table, "reach.max_level", 2)
    if not 0 <= max_level <= 6:
        raise c.fail("reach.max_level", f"{max_level}: must be between 0 and 6")
    graph_level = None
    if "graph_level" in table:
        graph_level = c.integer(table, "reach.graph_level", 0)
        if not 0 <= graph_level <= MAX_GRAPH_LEVEL:
            raise c.fail("reach.graph_level", f"{graph_level}: must be between 0 and {MAX_GRAPH_LEVEL}")
    pieces = c.integers(table, "reach.pieces", 2, list(ReachSettings.pieces))
    if not all(1 <= n <= MAX_PIECES for n in pieces):
        raise c.fail("reach.pieces", f"{pieces[0]} × {pieces[1]}: each must be between 1 and {MAX_PIECES}")
    sets_level = None
    if "sets_level" in table:
        sets_level = c.integer(table, "reach.sets_level", 0)
        if not 0 <= sets_level <= MAX_SETS_LEVEL:
            raise c.fail("reach.sets_level", f"{sets_level}: must be between 0 and {MAX_SETS_LEVEL}")
    return ReachSettings(method, steps, budget, max_level, graph_level, (pieces[0], pieces[1]), sets_level=sets_level)


def settings_from(path, table: dict, base: Settings | None = None) -> Settings:
    """`Settings` from a ``[settings]`` table (types checked against the defaults), over ``base``."""
    base = base or Settings()
    fields = base.flat()
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ProblemError(f"{path}: unknown key settings.{unknown[0]} (known: {', '.join(sorted(fields))})")
    values = {}
    for key, value in table.items():
        want = type(fields[key])
        ok = isinstance(value, want) and not (want is int and isinstance(value, bool))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            raise ProblemError(f"{path}: settings.{key} must be {want.__name__}, got {value!r}")
        values[key] = value
    return replace_settings(base, values, source=str(path))


def replace_settings(settings: Settings, changes: dict, *, source: str = "settings") -> Settings:
    """``settings`` with ``changes`` by their ``[settings]`` names (a `Search` field goes to ``search``, a
    `RECALL_ALIASES` one to ``recall_search``), checked (`check_settings`)."""
    rest = {k: v for k, v in changes.items() if k not in SEARCH_FIELDS and k not in RECALL_ALIASES}
    search = _replace_search(settings.search, changes, {k: k for k in SEARCH_FIELDS}, source)
    recall = _replace_search(settings.recall_search, changes, RECALL_ALIASES, source)
    new = dataclasses.replace(settings, search=search, recall_search=recall, **rest)
    return check_settings(new, source=source)


def _replace_search(search: Search, changes: dict, names: dict[str, str], source: str) -> Search:
    """``search`` with the ``changes`` named in ``names`` (``[settings]`` name -> field); a value out of range
    raises one `ProblemError` by its ``[settings]`` name."""
    try:
        return search.replace(**{names[k]: v for k, v in changes.items() if k in names})
    except SearchError as e:
        key = next(k for k, f in names.items() if f == e.field)
        raise ProblemError(f"{source}: settings.{key} = {e.value!r} is out of range") from None


def check_settings(settings: Settings, *, source: str = "settings") -> Settings:
    """Refuse settings no run can use (non-positive or infinite tolerances, sizes); returns them unchanged.
    (The search fields are checked by `Search` itself.)"""
    s = settings
    problems = [
        ("chunk_size", s.chunk_size >= 1),
        ("grid_exit", s.grid_exit in ("clamp", "fail")),
        ("recall_images", s.recall_images >= 0),
        ("recall_chunk", s.recall_chunk >= 1),
        ("r_max", 0 < s.r_max < math.inf),
        ("seed", s.seed >= 0),
    ]
    for key, ok in problems:
        if not ok:
            raise ProblemError(f"{source}: settings.{key} = {getattr(s, key)!r} is out of range")
    return settings


def _resolve_dynamics_spec(path: Path, spec: str) -> str:
    module, sep, func = spec.rpartition(":")
    if not sep or not module or not func:
        raise ProblemError(f'{path}: dynamics {spec!r}: expected "taxi", "module:function" or "file.py:function"')
    if module.endswith(".py"):
        file = Path(module)
        if not file.is_absolute():
            file = path.parent / file
        if not file.is_file():
            raise ProblemError(f"{path}: dynamics: file {file} not found")
        return f"{file.resolve()}:{func}"
    return spec


def load_dynamics(spec: str, *, source="dynamics") -> Callable:
    """Import a user dynamics function ``"module:function"`` or ``"/path/file.py:function"``."""
    module_name, _, func = spec.rpartition(":")
    try:
        if module_name.endswith(".py"):
            loader = importlib.util.spec_from_file_location(f"verigan_dynamics_{Path(module_name).stem}", module_name)
            if loader is None or loader.loader is None:
                raise ImportError(f"cannot load {module_name}")
            module = importlib.util.module_from_spec(loader)
            loader.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except Exception as e:  # noqa: BLE001 - any failure of user code is reported the same way
        raise ProblemError(f"{source}: dynamics {spec!r}: cannot import {module_name} ({e})") from None
    fn = getattr(module, func, None)
    if not callable(fn):
        raise ProblemError(f"{source}: dynamics {spec!r}: {module_name} has no function {func!r}")
    return fn


class _Checker:
    """Type checks for TOML values; each failure names the file and the key."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, problem: str) -> ProblemError:
        return ProblemError(f"{self.path}: {key}: {problem}")

    def keys(self, where: str, table: dict, allowed: set[str]) -> None:
        unknown = sorted(set(table) - allowed)
        if unknown:
            key = f"{where}.{unknown[0]}" if where else unknown[0]
            raise ProblemError(f"{self.path}: unknown key {key} (known: {', '.join(sorted(allowed))})")

    def table(self, data: dict, key: str) -> dict:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a table, got {value!r}")
        return value

    def number(self, data: dict, key: str, default: float) -> float:
        value = data.get(key.rpartition(".")[2], default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {value!r}")
        return float(value)

    def integer(self, data: dict, key: str, default: int) -> int:
        value = data.get(key.rpartition(".")[2], default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        return value

    def _list(self, data, key, n, default, kinds, what):
        value = data.get(key.rpartition(".")[2], default)
        if not isinstance(value, list | tuple) or (n is not None and len(value) != n):
            count = f"{n} " if n is not None else ""
            raise self.fail(key, f"must be a list of {count}{what}, got {value!r}")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, kinds):
                raise self.fail(key, f"must be a list of {what}, got {value!r}")
        return list(value)

    def numbers(self, data, key, n, default) -> list[float]:
        return [float(v) for v in self._list(data, key, n, default, int | float, "numbers")]

    def integers(self, data, key, n, default) -> list[int]:
        return self._list(data, key, n, default, int, "integers")

    def strings(self, data, key, n, default) -> list[str]:
        return self._list(data, key, n, default, str, "strings")

    def network(self, data: dict, key: str) -> NetworkSource:
        value = data[key]
        if isinstance(value, str):
            value = {"file": value}
        if not isinstance(value, dict):
            raise self.fail(key, "must be a file name or a table {file, nnet_normalization, input_scale}")
        self.keys(key, value, _NETWORK_KEYS)
        file = value.get("file")
        if not isinstance(file, str):
            raise self.fail(f"{key}.file", "must be a file name")
        if file.startswith(EMBEDDED):
            names = {"generator": ("supervised", "adversarial"), "controller": ("controller",)}.get(key, ())
            if file[len(EMBEDDED) :] not in names:
                shipped = ", ".join(EMBEDDED + n for n in names) or "none"
                raise self.fail(key, f"unknown embedded network {file!r} (shipped for {key}: {shipped})")
        else:
            p = Path(file)
            if not p.is_absolute():
                p = self.path.parent / p
            if not p.is_file():
                raise self.fail(key, f"network file {p} not found")
            if p.suffix.lower() not in FORMATS:
                raise self.fail(key, f"{p}: unknown network format {p.suffix!r} (.nnet, .onnx or .pt)")
            file = str(p)
        norm = value.get("nnet_normalization", "apply")
        if norm not in ("apply", "ignore"):
            raise self.fail(f"{key}.nnet_normalization", f'must be "apply" or "ignore", got {norm!r}')
        scale = value.get("input_scale")
        if scale is not None:
            scale = tuple(self.numbers(value, f"{key}.input_scale", None, None))
        return NetworkSource(file, norm, scale)


T = TypeVar("T")


def _two(values: Sequence[T]) -> tuple[T, T]:
    """The two values of a list `_Checker` has checked to hold two."""
    first, second = values
    return first, second


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value
