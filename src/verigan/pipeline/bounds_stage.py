"""The control-bounds stage: per-cell certified [φ_min, φ_max] of the whole grid, stored chunk by chunk.

Control bounds are computed in fixed chunks of ``settings.chunk_size`` cells (flat C order of the grid), each
chunk one independent `control_bounds` call with the same settings, so a resumed, multi-process (``workers``)
or Ray run gives exactly the results of one uninterrupted process.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from verigan._errors import StoreError
from verigan._parallel import in_processes, on_ray
from verigan._parallel import spans as chunk_spans
from verigan.networks.network import Network
from verigan.pipeline.problem import Problem, Settings
from verigan.pipeline.store import STORE_VERSION, Progress, Store, key_of, no_progress, write_npz_atomic

if TYPE_CHECKING:
    from verigan.reach.cells import ControlTable


@dataclass(frozen=True, eq=False)
class BoundsResult:
    """What the control-bounds stage gives: the grid's control table and how it was found.

    Attributes:
        table: the `verigan.reach.cells.ControlTable` of the grid (flat C order).
        n_splits: (C, 2) branch-and-bound splits of each cell's (min, max) bound.
        key: the store key; chunks, computed_chunks, reused_chunks: the store's chunks of the table.
    """

    table: ControlTable
    n_splits: np.ndarray
    key: str
    chunks: int
    computed_chunks: int
    reused_chunks: int


def cells(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (C, 2) of the grid's cells, flat C order (i1 · n2 + i2)."""
    from verigan.reach.cells import Grid

    return Grid(*problem.edges()).cell_boxes()


def bounds_key(problem: Problem, control: Network) -> str:
    """The store key of the control bounds: network weights, grid, latent box and B&B settings."""
    s = problem.settings
    settings = {
        "stage": "bounds",
        "version": STORE_VERSION,
        "edges": [e.tolist() for e in problem.edges()],
        "latent_bound": problem.latent_bound,
        **s.search.key_fields(),
        "chunk_size": s.chunk_size,
    }
    return key_of(settings, *_network_arrays(control))


def chunk_bounds(control: Network, lower, upper, settings: Settings, latent_bound: float, progress=None) -> dict:
    """Control bounds of one chunk of cells: one independent `control_bounds` call -> arrays to store."""
    from verigan.optimize import control_bounds

    r = control_bounds(
        control,
        lower,
        upper,
        settings.search,
        latent_bound=latent_bound,
        progress=progress,
        chunk=max(1, len(lower)),  # the stored chunk is one search, whatever its size
    )
    return {
        "phi_min": r.phi_min,
        "phi_max": r.phi_max,
        "gap_min": r.gap_min,
        "gap_max": r.gap_max,
        "converged": r.converged,
        "n_splits": r.n_splits,
    }


def _chunk_job(args):
    control, lower, upper, settings, latent_bound = args
    return chunk_bounds(control, lower, upper, settings, latent_bound)


_CHUNK_KEYS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits")


def compute_bounds(
    problem: Problem,
    control: Network,
    store: Store,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: Progress = no_progress,
) -> BoundsResult:
    """Per-cell control bounds of the whole grid, reusing stored chunks and storing each new one at once."""
    s = problem.settings
    lower, upper = cells(problem)
    n = lower.shape[0]
    key = bounds_key(problem, control)
    store.open(key, {"stage": "bounds", "problem": problem.to_dict(), "cells": n})
    spans = list(enumerate(chunk_spans(n, s.chunk_size)))
    done = store.chunks(key)
    for i, chunk in done.items():
        size = spans[i][1].stop - spans[i][1].start if i < len(spans) else -1
        if any(k not in chunk for k in _CHUNK_KEYS) or any(chunk[k].shape[:1] != (size,) for k in _CHUNK_KEYS):
            raise StoreError(
                f"{store.folder(key)}/chunk-{i:05d}.npz: not a chunk of this grid "
                f"(expected {size} cells with {', '.join(_CHUNK_KEYS)})",
                hint="delete the file; the run recomputes that chunk",
            )
        lo, hi = chunk["phi_min"], chunk["phi_max"]
        if not (np.issubdtype(lo.dtype, np.floating) and np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(
            lo > hi
        ):
            raise StoreError(
                f"{store.folder(key)}/chunk-{i:05d}.npz: control bounds that are not finite or have phi_min > phi_max",
                hint="delete the file; the run recomputes that chunk",
            )
    todo = [(i, sl) for i, sl in spans if i not in done]
    counter = [sum(sl.stop - sl.start for i, sl in spans if i in done)]
    progress("bounds", counter[0], n)

    def finished(i, arrays):
        store.put(key, i, arrays)
        done[i] = arrays

    if todo and (ray_address is not None or workers > 1):
        jobs = [(control, lower[sl], upper[sl], s, problem.latent_bound) for _, sl in todo]
        if ray_address is not None:
            results = on_ray(_chunk_job, jobs, ray_address)
        else:
            results = in_processes(_chunk_job, jobs, workers)
        for k, arrays in results:
            i, sl = todo[k]
            finished(i, arrays)
            counter[0] += sl.stop - sl.start
            progress("bounds", counter[0], n)
    else:
        for i, sl in todo:
            base = counter[0]
            seen = [0]

            def inner(which, part, base=base, seen=seen):
                seen[0] += len(which)
                progress("bounds", base + seen[0], n)

            finished(i, chunk_bounds(control, lower[sl], upper[sl], s, problem.latent_bound, inner))
            counter[0] = base + (sl.stop - sl.start)
            progress("bounds", counter[0], n)
    arrays = {k: np.concatenate([done[i][k] for i, _ in spans]) for k in _CHUNK_KEYS}
    table = control_table(problem, arrays)
    return BoundsResult(table, arrays["n_splits"], key, len(spans), len(todo), len(spans) - len(todo))


def control_table(problem: Problem, arrays: dict) -> ControlTable:
    """The `verigan.reach.cells.ControlTable` of the grid from `compute_bounds`'s arrays."""
    from verigan.reach.cells import ControlTable, Grid, Partition

    part = Partition.from_grid(Grid(*problem.edges()))
    a = arrays
    return ControlTable(part, a["phi_min"], a["phi_max"], a["gap_min"], a["gap_max"], a["converged"])


def save_bounds(path, problem: Problem, result: BoundsResult) -> None:
    """Write a `BoundsResult` as a bounds ``.npz`` (`verigan.reach.cells.bounds_arrays`, the layout of
    ``verigan bounds``), the problem as its settings and the store key as their hash."""
    from verigan.reach.cells import Grid, bounds_arrays

    t = result.table
    cells = {k: getattr(t, k) for k in ("phi_min", "phi_max", "gap_min", "gap_max", "converged")}
    cells.update(n_splits_min=result.n_splits[:, 0], n_splits_max=result.n_splits[:, 1])
    settings = json.dumps(problem.to_dict(), sort_keys=True)
    write_npz_atomic(path, bounds_arrays(Grid(*problem.edges()), cells, settings=settings, settings_hash=result.key))


BOUNDS_FILE_VERSION = 8
"""Version of a bounds file's settings hash (`file_key`); 8: the hash names the control network's weights,
so every option that changes them (coefficients, image scale and shift, conventions) changes it."""


def _network_arrays(control: Network) -> list[np.ndarray]:
    weights = [a for layer in zip(control.weights, control.biases, strict=True) for a in layer]
    transforms = [np.asarray(x, dtype=np.float64) for x in (control.input_offset, control.input_scale) if x is not None]
    domain = [] if control.domain is None else [np.asarray(d, dtype=np.float64) for d in control.domain]
    return [*weights, *transforms, *domain]


def file_key(edges, latent_bound: float, search, control: Network) -> str:
    """The settings hash of a bounds file: what its cells depend on (the control network's weights, the grid,
    the latent box, the search); not the chunking or the processes, which never change a result."""
    settings = {
        "stage": "bounds-file",
        "version": BOUNDS_FILE_VERSION,
        "edges": [np.asarray(e).tolist() for e in edges],
        "latent_bound": latent_bound,
        **{k: v for k, v in search.key_fields().items() if k != "batch_size"},
        "splits_per_round": search.splits_per_round,
    }
    return key_of(settings, *_network_arrays(control))


_FILE_CELLS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits_min", "n_splits_max")


def _resume_file(path, key: str, shape) -> dict[str, np.ndarray] | None:
    """The cells of an existing bounds file with this settings hash (NaN where not computed yet)."""
    from pathlib import Path

    from verigan.reach.cells import load_bounds

    path = Path(path)
    if not path.exists():
        return None
    previous = load_bounds(path)
    stored = previous.settings.get("settings_hash")
    if stored is None or str(stored) != key:
        try:
            version = json.loads(str(previous.settings.get("settings", "{}"))).get("bounds_version")
        except (ValueError, AttributeError):
            version = None
        older = isinstance(version, int) and version < BOUNDS_FILE_VERSION
        raise StoreError(
            f"{path}: exists with different settings (network, grid, tolerance or conventions)"
            + (f"; written by an older verigan (bounds version {version})" if older else ""),
            hint="give another --out, or delete the file to start over",
        )
    t = previous.table
    zeros = np.zeros(shape)
    return {
        "phi_min": t.phi_min.reshape(shape),
        "phi_max": t.phi_max.reshape(shape),
        "gap_min": t.gap_min.reshape(shape),
        "gap_max": t.gap_max.reshape(shape),
        "converged": t.converged.reshape(shape),
        "n_splits_min": np.asarray(previous.settings.get("n_splits_min", zeros)).reshape(shape),
        "n_splits_max": np.asarray(previous.settings.get("n_splits_max", zeros)).reshape(shape),
    }


def _cells_job(args):
    control, lower, upper, search, latent_bound = args
    from verigan.optimize import control_bounds

    return control_bounds(control, lower, upper, search, latent_bound=latent_bound, chunk=len(lower))


def bound_cells(control, lower, upper, search, latent_bound, *, chunk, workers=1, ray_address=None, progress=None):
    """`control_bounds` of cells in consecutive chunks of ``chunk``, in ``workers`` processes or as Ray tasks:
    each chunk an independent search, so the results are those of one process; ``progress(which, part)``."""
    from verigan.optimize import control_bounds

    if ray_address is None:
        control_bounds(
            control, lower, upper, search, latent_bound=latent_bound, progress=progress, workers=workers, chunk=chunk
        )
        return
    parts = [np.arange(len(lower))[sl] for sl in chunk_spans(len(lower), chunk)]
    jobs = [(control, lower[sp], upper[sp], search, latent_bound) for sp in parts]
    for k, part in on_ray(_cells_job, jobs, ray_address):
        if progress is not None:
            progress(parts[k], part)


def fill_bounds_file(
    path,
    problem: Problem,
    control: Network,
    *,
    selection: tuple[slice, slice],
    settings: dict,
    chunk: int | None = None,
    workers: int = 1,
    ray_address: str | None = None,
    on_start=None,
    progress=None,
) -> dict[str, np.ndarray]:
    """Control bounds of the ``selection`` of the problem's grid cells into the bounds file ``path`` (``verigan
    bounds``), with the problem's latent box and search.

    Cells already in the file (same `file_key`) are kept; finished cells are written as they complete (every
    2 s, atomically, and when interrupted), so a killed run loses no finished work.

    Arguments:
        settings: provenance written with the file (JSON); its hash is `file_key`.
        chunk: cells per search (default: an eighth of the selection, at most 256; results never depend on it).
        on_start: called with (cells to compute, cells already in the file); progress: called with cells done.

    Returns:
        The file's cell arrays, (n_p, n_θ) each.
    """
    import time

    from verigan.reach.cells import Grid, bounds_arrays

    edges, search, latent_bound = problem.edges(), problem.settings.search, problem.latent_bound
    grid = Grid(*edges)
    shape = grid.shape
    key = file_key(edges, latent_bound, search, control)
    state = _resume_file(path, key, shape) or {
        **{k: np.full(shape, np.nan) for k in _FILE_CELLS[:4]},
        "converged": np.zeros(shape, dtype=bool),
        "n_splits_min": np.zeros(shape),
        "n_splits_max": np.zeros(shape),
    }
    wanted = np.zeros(shape, dtype=bool)
    wanted[selection] = True
    todo = np.argwhere(wanted & ~np.isfinite(state["phi_min"]))
    if chunk is None:  # from the selection, not the cells left: a resumed run keeps the chunk size
        chunk = max(1, min(256, -(-int(wanted.sum()) // 8)))
    text = json.dumps({**settings, "bounds_version": BOUNDS_FILE_VERSION}, sort_keys=True)

    def save():
        write_npz_atomic(path, bounds_arrays(grid, state, settings=text, settings_hash=key))

    save()
    if on_start is not None:
        on_start(len(todo), int(wanted.sum()) - len(todo))
    if not len(todo):
        return state
    p_edges, t_edges = edges
    lo = np.stack([p_edges[todo[:, 0]], t_edges[todo[:, 1]]], axis=1)
    hi = np.stack([p_edges[todo[:, 0] + 1], t_edges[todo[:, 1] + 1]], axis=1)
    last_save = [time.monotonic()]

    def finished(which, part):
        ip, it = todo[which, 0], todo[which, 1]
        for k in _FILE_CELLS[:5]:
            state[k][ip, it] = getattr(part, k)
        state["n_splits_min"][ip, it] = part.n_splits[:, 0]
        state["n_splits_max"][ip, it] = part.n_splits[:, 1]
        if progress is not None:
            progress(len(which))
        if time.monotonic() - last_save[0] > 2.0:
            save()
            last_save[0] = time.monotonic()

    try:
        bound_cells(
            control, lo, hi, search, latent_bound, chunk=chunk, workers=workers, ray_address=ray_address,
            progress=finished,
        )  # fmt: skip
    finally:
        save()  # an interrupted run keeps every cell finished so far
    return state
