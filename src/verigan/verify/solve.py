"""Verify an ONNX network against a VNN-LIB property: cases, processes, counterexample checks, verdicts.

`solve` decides each case (an input box and its disjunction, `verigan.verify.vnnlib.Case`) in turn with
`verigan.verify.search.search`: the main process attacks and starts the proof; when the proof has more than a
few open sub-boxes and more than one worker is asked for, the open sub-boxes are dealt out to the worker
processes, which search their pieces to the end (the first ``sat`` stops the others; they skip the first
attack, which the main process ran, and race smaller ones). ``unsat`` needs every
piece of every case ``unsat``. A candidate counterexample is reported ``sat`` only after `Checker` accepts it:
the input rounded to float32 (what the ONNX model computes in) lies inside the file's box, and the violation
holds at it both in float64 (`Network.evaluate`) and in onnxruntime; the reported outputs are onnxruntime's.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from verigan._typing import Array
from verigan.bounds.base import Layers
from verigan.networks.network import Network
from verigan.verify.search import DEFAULT_SETTINGS, Outcome, SearchSettings, proof_box, search
from verigan.verify.vnnlib import Case, Property

PIECES_PER_WORKER = 8
"""Open sub-boxes per worker at which the main process deals the proof out (finer pieces balance the load)."""

HANDOFF_SECONDS = 2.0
"""The main process searches alone this long before dealing out: most instances end sooner, and a hand-off
costs a bound of each piece again and the workers' own attacks."""


@dataclass(frozen=True)
class Counterexample:
    """An input ``x`` in the property's box and the network's outputs ``y`` there (which violate it)."""

    x: Array
    y: Array

    def vnncomp(self) -> str:
        """VNN-COMP's format: ``((X_0 v) ... (Y_0 v) ...)``, one pair a line, numbers that read back exactly."""
        pairs = [f"(X_{i} {float(v)!r})" for i, v in enumerate(self.x)]
        pairs += [f"(Y_{j} {float(v)!r})" for j, v in enumerate(self.y)]
        return "(" + "\n ".join(pairs) + ")\n"


@dataclass(frozen=True)
class Verdict:
    """``result`` (sat, unsat, timeout, unknown, error), wall ``seconds``, the checked counterexample of a sat
    verdict, and the sub-boxes bounded."""

    result: str
    seconds: float
    counterexample: Counterexample | None = None
    boxes: int = 0


class Checker:
    """Checks candidate counterexamples of one network, in float64 and (given its ONNX file) in onnxruntime."""

    def __init__(self, network: Network, onnx_path=None):
        self.network = network
        self.onnx_path = None if onnx_path is None else str(onnx_path)
        self._session: Any | None = None  # an onnxruntime.InferenceSession, made on first use

    def _runtime(self, x: Array) -> Array:
        import onnxruntime as ort

        if self._session is None:
            options = ort.SessionOptions()
            options.intra_op_num_threads = 1
            options.inter_op_num_threads = 1
            self._session = ort.InferenceSession(self.onnx_path, options, providers=["CPUExecutionProvider"])
        spec = self._session.get_inputs()[0]
        dtype = np.float64 if spec.type == "tensor(double)" else np.float32
        shape = [1 if not isinstance(s, int) else s for s in spec.shape]
        out = self._session.run(None, {spec.name: x.astype(dtype).reshape(shape)})[0]
        return np.asarray(out, dtype=np.float64).reshape(-1)

    def check(self, case: Case, x: Array) -> Counterexample | None:
        """The counterexample at ``x`` (rounded to float32, kept inside the box), or None if it fails a check."""
        x32 = np.asarray(x, dtype=np.float64).astype(np.float32)
        lo, hi = case.lower, case.upper
        x32 = np.where(x32 < lo, np.nextafter(x32, np.float32(np.inf)), x32)
        x32 = np.where(x32 > hi, np.nextafter(x32, np.float32(-np.inf)), x32)
        point = x32.astype(np.float64)
        if not np.all((point >= lo) & (point <= hi)):
            return None
        y64 = self.network.evaluate(point[None])[0]
        if not case.holds(y64[None])[0]:
            return None
        if self.onnx_path is None:
            return Counterexample(point, y64)
        y = self._runtime(point)
        if y.shape != y64.shape or not case.holds(y[None])[0]:
            return None
        return Counterexample(point, y)


class _Accept:
    """A search's ``accept`` for one case: a candidate is reported only as the checker's counterexample, which it
    keeps (``found``)."""

    def __init__(self, checker: Checker, case: Case):
        self.checker, self.case = checker, case
        self.found: Counterexample | None = None

    def __call__(self, x: Array) -> Array | None:
        cx = self.checker.check(self.case, x)
        if cx is None:
            return None
        self.found = cx
        return cx.x


# --- worker processes --------------------------------------------------------------------------------------

_STOP = None
_CACHE: dict = {}


def _init_worker(stop) -> None:
    global _STOP
    _STOP = stop
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _warm(_) -> None:
    """Load the compiled kernel (numba's cache) in a new process. numba specialises the kernel on the network's
    depth, so in a fresh checkout the first instance of each depth still compiles it (tens of seconds:
    bench/README.md); the cache then serves every later run."""
    rng = np.random.default_rng(0)
    net = Network((rng.normal(size=(4, 2)), rng.normal(size=(1, 4))), (np.zeros(4), np.zeros(1)))
    case = Case(np.zeros(2), np.ones(2), (_never(1),))
    search(Layers.of(net), case, np.zeros((1, 2)), np.ones((1, 2)), deadline=time.monotonic() + 60)


def _never(m: int):
    from verigan.verify.vnnlib import Conjunction

    return Conjunction(np.zeros((1, m)), np.array([-1.0]), np.zeros(1, dtype=bool))


def _piece(key, network, onnx_path, case, lower, upper, deadline, settings) -> tuple[Outcome, Counterexample | None]:
    """A worker's task: search the sub-boxes ``lower, upper`` of ``case`` to the end (or the deadline, or a stop)."""
    if _CACHE.get("key") != key:
        _CACHE.clear()
        _CACHE.update(key=key, layers=Layers.of(network), checker=Checker(network, onnx_path))
    layers, checker = _CACHE["layers"], _CACHE["checker"]
    stop = _STOP
    assert stop is not None  # set by _init_worker in every worker process
    accept = _Accept(checker, case)
    outcome = search(
        layers,
        case,
        lower,
        upper,
        deadline=deadline,
        settings=settings,
        attack_box=(case.lower, case.upper),
        stop=stop.is_set,
        accept=accept,
    )
    if outcome.result == "sat":
        stop.set()
    return Outcome(outcome.result, outcome.point, outcome.boxes), accept.found


class Workers:
    """A pool of worker processes (spawned once, reused for every instance), or none for ``n = 1``."""

    def __init__(self, n: int):
        self.n = n
        self.pool = None
        _warm(0)  # this process searches too
        if n > 1:
            ctx = multiprocessing.get_context("spawn")
            self.stop = ctx.Event()
            self.pool = ctx.Pool(n, initializer=_init_worker, initargs=(self.stop,))
            self.pool.map(_warm, range(n), chunksize=1)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _combine(results: list[str]) -> str:
    for r in ("sat", "unknown", "timeout"):
        if r in results:
            return r
    return "unsat"


def solve_case(
    network: Network,
    layers: Layers,
    case: Case,
    checker: Checker,
    deadline: float,
    workers: Workers,
    settings: SearchSettings,
    key,
) -> tuple[str, Counterexample | None, int]:
    """One case: ``(result, counterexample, boxes bounded)``."""
    accept = _Accept(checker, case)
    lo, hi = network.restrict_box(*proof_box(case.lower, case.upper))
    parallel = workers.pool is not None
    first = search(
        layers,
        case,
        lo[None],
        hi[None],
        deadline=deadline,
        settings=settings,
        attack_box=(case.lower, case.upper),
        accept=accept,
        min_open=PIECES_PER_WORKER * workers.n if parallel else None,
        min_seconds=HANDOFF_SECONDS,
    )
    if first.result != "unknown" or first.pending is None or not parallel:
        return first.result, accept.found, first.boxes
    # deal the open sub-boxes out, interleaved (neighbours in the depth-first stack are alike in difficulty)
    plo, phi = first.pending
    n_pieces = min(plo.shape[0], PIECES_PER_WORKER * workers.n)
    workers.stop.clear()
    pool = workers.pool
    assert pool is not None  # workers.stop exists only with a pool
    tasks = [
        pool.apply_async(
            _piece,
            (
                key,
                network,
                checker.onnx_path,
                case,
                plo[i::n_pieces],
                phi[i::n_pieces],
                deadline,
                replace(settings, seed=settings.seed + 1 + i, first_attack=False),
            ),
        )  # fmt: skip
        for i in range(n_pieces)
    ]
    results, boxes, cx = [], first.boxes, None
    for task in tasks:
        outcome, piece_cx = task.get()
        results.append(outcome.result)
        boxes += outcome.boxes
        if outcome.result == "sat" and cx is None:
            cx = piece_cx
    workers.stop.clear()
    if "sat" in results:
        return "sat", cx, boxes
    return _combine(results), None, boxes


def solve(
    network: Network,
    prop: Property,
    *,
    onnx_path=None,
    timeout: float = 116.0,
    workers: Workers | None = None,
    settings: SearchSettings = DEFAULT_SETTINGS,
    started: float | None = None,
) -> Verdict:
    """Decide ``prop`` on ``network`` within ``timeout`` seconds (counted from ``started``, a `time.monotonic`
    time, default now)."""
    started = time.monotonic() if started is None else started
    deadline = started + timeout
    own = workers is None
    if workers is None:
        workers = Workers(1)
    try:
        if prop.n_inputs != network.n_inputs or prop.n_outputs != network.n_outputs:
            from verigan._errors import InputError

            raise InputError(
                f"{prop.path}: declares {prop.n_inputs} inputs and {prop.n_outputs} outputs, the network has "
                f"{network.n_inputs} and {network.n_outputs}"
            )
        layers = Layers.of(network)
        checker = Checker(network, onnx_path)
        key = (str(onnx_path), id(network), time.time())
        results, boxes = [], 0
        for case in prop.cases:
            result, cx, b = solve_case(network, layers, case, checker, deadline, workers, settings, key)
            boxes += b
            results.append(result)
            if result == "sat":
                return Verdict("sat", time.monotonic() - started, cx, boxes)
            if result != "unsat":
                break
        return Verdict(_combine(results), time.monotonic() - started, None, boxes)
    finally:
        if own:
            workers.close()


def instance_name(onnx: str, vnnlib: str) -> str:
    """A file name for an instance's counterexample: ``<onnx stem>__<vnnlib stem>.counterexample``."""
    return f"{Path(onnx).stem}__{Path(vnnlib).stem}.counterexample"
