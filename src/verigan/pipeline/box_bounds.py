"""Certified control bounds over state boxes, stored as they finish: the one way verigan computes them.

`StoredBounds` takes (K, 2) state boxes (p m, θ deg) and gives each box's certified [φ_min, φ_max] (degrees,
over the box × the latent box) with its gaps, convergence and splits: the grid's cells for the control-bounds
stage (`verigan.pipeline.bounds_stage.compute_bounds`, behind ``verigan run``, ``verigan bounds`` and ``verigan
reach --network``) and the sub-cells and carried boxes of the refinement (the ``bounds_fn`` of
`verigan.reach.multistep.refine_edges`).

The store (`verigan.pipeline.store`) holds one key per network, latent box and search (`bounds_key`); each of
its chunks is one `control_bounds` call's boxes and results, written as soon as it finishes, so a killed run
loses at most the chunks in flight. A call looks every box up by its corners among the stored ones and bounds
the missing boxes of each consecutive group of ``chunk`` boxes in one call, here, in worker processes or on Ray
(`verigan._parallel.Workers`). With `Search.splits_per_round` fixed every box's search is independent of the
others, so results depend neither on the workers, the chunking nor what was stored before.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verigan._errors import StoreError
from verigan._parallel import Workers, spans
from verigan.networks.network import Network
from verigan.optimize.search import Search
from verigan.pipeline.store import STORE_VERSION, Store, key_of

FIELDS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits")
"""What each box gets; ``n_splits`` is (K, 2): the splits of its (min, max) bound."""

OnDone = Callable[[np.ndarray, dict], None]
"""``on_done(rows, arrays)``: the boxes ``rows`` of a call are finished (computed or found), with their `FIELDS`."""


def bounds_key(control: Network, search: Search, latent_bound: float) -> str:
    """The store key of control bounds: the control network's weights (every convention that changes them
    changes the key), the latent box and the search."""
    weights = [a for layer in zip(control.weights, control.biases, strict=True) for a in layer]
    transforms = [np.asarray(x, dtype=np.float64) for x in (control.input_offset, control.input_scale) if x is not None]
    domain = [] if control.domain is None else [np.asarray(d, dtype=np.float64) for d in control.domain]
    settings = {"stage": "box bounds", "version": STORE_VERSION, "latent_bound": latent_bound, **search.key_fields()}
    return key_of(settings, *weights, *transforms, *domain)


def empty(n: int) -> dict[str, np.ndarray]:
    """`FIELDS` of ``n`` boxes not bounded yet: NaN bounds and gaps, not converged, no splits."""
    nan = np.full(n, np.nan)
    return {"phi_min": nan, "phi_max": nan.copy(), "gap_min": nan.copy(), "gap_max": nan.copy(),
            "converged": np.zeros(n, dtype=bool), "n_splits": np.zeros((n, 2), dtype=np.int64)}  # fmt: skip


def _job(args) -> dict:
    """One chunk: one independent `control_bounds` call on its boxes -> `FIELDS`."""
    network, lower, upper, search, latent_bound = args
    from verigan.optimize import control_bounds

    r = control_bounds(network, lower, upper, search, latent_bound=latent_bound, chunk=max(1, lower.shape[0]))
    return {f: getattr(r, f) for f in FIELDS}


@dataclass(frozen=True, eq=False)
class Bounded:
    """What `StoredBounds.bound` gives: `FIELDS` of every box asked, and the call's groups of ``chunk`` boxes
    (``chunks``), of which ``computed_chunks`` had boxes to compute."""

    arrays: dict[str, np.ndarray]
    chunks: int
    computed_chunks: int


class _Index:
    """The stored boxes of one key: corners -> row of the concatenated chunks."""

    def __init__(self, store: Store, key: str):
        self.rows: dict[bytes, int] = {}
        self.size = 0
        self.parts: list[dict[str, np.ndarray]] = []
        self._joined: dict[str, np.ndarray] | None = None
        chunks = store.chunks(key)
        self.next = max(chunks, default=-1) + 1
        for i, chunk in sorted(chunks.items()):
            _check_chunk(store.folder(key) / f"chunk-{i:05d}.npz", chunk)
            self.add(chunk)

    def add(self, chunk: dict[str, np.ndarray]) -> None:
        for k, corners in enumerate(_corners(chunk["lower"], chunk["upper"])):
            self.rows[corners] = self.size + k
        self.size += len(chunk["phi_min"])
        self.parts.append(chunk)
        self._joined = None

    def find(self, lower, upper) -> np.ndarray:
        """(K,) the row of each box, -1 where not stored."""
        return np.array([self.rows.get(c, -1) for c in _corners(lower, upper)], dtype=np.int64)

    def take(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        if not self.parts:
            return empty(0)
        if self._joined is None:
            self._joined = {f: np.concatenate([p[f] for p in self.parts]) for f in FIELDS}
        return {f: self._joined[f][rows] for f in FIELDS}


def _corners(lower, upper) -> list[bytes]:
    both = np.ascontiguousarray(np.concatenate([lower, upper], axis=1), dtype=np.float64)
    return [row.tobytes() for row in both]


def _check_chunk(path, chunk: dict) -> None:
    """A stored chunk is refused (one line naming it) unless it has the boxes and `FIELDS` of one call, sound."""
    n = chunk["lower"].shape[0] if "lower" in chunk and chunk["lower"].ndim == 2 else -1
    shapes = {"lower": (n, 2), "upper": (n, 2), "n_splits": (n, 2), **{f: (n,) for f in FIELDS[:5]}}
    if n < 0 or any(k not in chunk or chunk[k].shape != shape for k, shape in shapes.items()):
        raise StoreError(
            f"{path}: not a chunk of control bounds (expected lower, upper, {', '.join(FIELDS)} of one length)",
            hint="delete the file; the run recomputes that chunk",
        )
    lo, hi = chunk["phi_min"], chunk["phi_max"]
    if not (np.issubdtype(lo.dtype, np.floating) and np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(
        lo > hi
    ):
        raise StoreError(
            f"{path}: control bounds that are not finite or have phi_min > phi_max",
            hint="delete the file; the run recomputes that chunk",
        )


class StoredBounds:
    """Control bounds of (K, 2) state boxes, stored chunk by chunk; called, ``(lower, upper) -> (phi_min,
    phi_max)`` (the ``bounds_fn`` of the refinement).

    Arguments:
        control: (z1, z2, p, θ) -> φ (degrees), one output.
        search: the `verigan.optimize.Search` of every bound; the attribute may be changed between calls (it
            is part of the key). latent_bound: the latent box [-b, b]².
        store: where chunks go; chunk: boxes per search (and per stored chunk).
        workers: processes (1: in this process), kept until `close`; ray_address: a Ray cluster instead.

    ``computed`` and ``found`` count the boxes computed and found in the store so far.
    """

    def __init__(
        self, control: Network, search: Search, latent_bound: float, store: Store, *, chunk: int = 64,
        workers: int = 1, ray_address: str | None = None,
    ):  # fmt: skip
        self.control, self.search, self.latent_bound = control, search, latent_bound
        self.store, self.chunk = store, chunk
        self.computed = self.found = 0
        self._workers = Workers(workers, ray_address)
        self._keys: dict[Search, str] = {}
        self._indexes: dict[str, _Index] = {}

    @classmethod
    def of(cls, problem, control: Network, store: Store, *, workers: int = 1, ray_address: str | None = None):
        """The problem's control bounds: its search, latent box and chunk size."""
        s = problem.settings
        return cls(
            control, s.search, problem.latent_bound, store, chunk=s.chunk_size, workers=workers,
            ray_address=ray_address,
        )  # fmt: skip

    @property
    def key(self) -> str:
        """The store key of the current search (`bounds_key`)."""
        if self.search not in self._keys:
            self._keys[self.search] = bounds_key(self.control, self.search, self.latent_bound)
        return self._keys[self.search]

    def _index(self) -> _Index:
        key = self.key
        if key not in self._indexes:
            self._indexes[key] = _Index(self.store, key)
        return self._indexes[key]

    def stored(self, lower, upper) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(K,) whether each box is stored, and the `FIELDS` of the stored ones (in order)."""
        index = self._index()
        rows = index.find(np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64))
        return rows >= 0, index.take(rows[rows >= 0])

    def bound(self, lower, upper, on_done: OnDone | None = None) -> Bounded:
        """`FIELDS` of every box: the stored ones found, the others computed and stored chunk by chunk."""
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        n = lower.shape[0]
        index, key = self._index(), self.key
        rows = index.find(lower, upper)
        arrays = empty(n)
        found = np.flatnonzero(rows >= 0)
        if found.size:
            for f, a in index.take(rows[found]).items():
                arrays[f][found] = a
            self.found += found.size
            if on_done is not None:
                on_done(found, {f: arrays[f][found] for f in FIELDS})
        groups = [np.arange(n)[sl] for sl in spans(n, self.chunk)]
        todo = [g[rows[g] < 0] for g in groups if (rows[g] < 0).any()]
        jobs = [(self.control, lower[t], upper[t], self.search, self.latent_bound) for t in todo]
        if todo:
            self.store.open(key, {"what": "control bounds over state boxes", "latent_bound": self.latent_bound,
                                  **self.search.key_fields()})  # fmt: skip
        for k, part in self._workers.run(_job, jobs):
            t = todo[k]
            chunk = {"lower": lower[t], "upper": upper[t], **part}
            self.store.put(key, index.next, chunk)
            index.next += 1
            index.add(chunk)
            for f in FIELDS:
                arrays[f][t] = part[f]
            self.computed += t.size
            if on_done is not None:
                on_done(t, part)
        return Bounded(arrays, len(groups), len(todo))

    def __call__(self, lower, upper) -> tuple[np.ndarray, np.ndarray]:
        a = self.bound(lower, upper).arrays
        return a["phi_min"], a["phi_max"]

    def close(self) -> None:
        """Stop the worker processes."""
        self._workers.close()

    def __enter__(self) -> StoredBounds:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
