"""The control-bounds stage: per-cell certified [φ_min, φ_max] of the whole grid, stored chunk by chunk.

Control bounds are computed in fixed chunks of ``settings.chunk_size`` cells (flat C order of the grid), each
chunk one independent `control_bounds` call with the same settings, so a resumed, multi-process (``workers``)
or Ray run gives exactly the results of one uninterrupted process.
"""

from __future__ import annotations

import json

import numpy as np

from verigan._errors import StoreError
from verigan._parallel import in_processes, on_ray
from verigan._parallel import spans as chunk_spans
from verigan.networks.network import Network
from verigan.pipeline.problem import Problem, Settings
from verigan.pipeline.store import STORE_VERSION, Progress, Store, key_of, no_progress, write_npz_atomic


def cells(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (C, 2) of the grid's cells, flat C order (i1 · n2 + i2)."""
    from verigan.reach.cells import Grid

    return Grid(*problem.edges()).cell_boxes()


def bounds_key(problem: Problem, control: Network) -> str:
    """The store key of the control bounds: network weights, grid, latent box and B&B settings."""
    s = problem.settings
    weights = [a for layer in zip(control.weights, control.biases, strict=True) for a in layer]
    transforms = [np.asarray(x, dtype=np.float64) for x in (control.input_offset, control.input_scale) if x is not None]
    domain = [] if control.domain is None else [np.asarray(d, dtype=np.float64) for d in control.domain]
    settings = {
        "stage": "bounds",
        "version": STORE_VERSION,
        "edges": [e.tolist() for e in problem.edges()],
        "latent_bound": problem.latent_bound,
        **s.search.key_fields(),
        "chunk_size": s.chunk_size,
    }
    return key_of(settings, *weights, *transforms, *domain)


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
) -> tuple[dict[str, np.ndarray], dict]:
    """Per-cell control bounds of the whole grid, reusing stored chunks and storing each new one at once.

    Returns:
        (arrays of the flat grid: phi_min, phi_max, gap_min, gap_max (C,), converged (C,), n_splits (C, 2);
        info: key, chunk counts).
    """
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
    info = {
        "key": key,
        "chunks": len(spans),
        "computed_chunks": len(todo),
        "reused_chunks": len(spans) - len(todo),
    }
    return arrays, info


def control_table(problem: Problem, arrays: dict):
    """The `verigan.reach.cells.ControlTable` of the grid from `compute_bounds`'s arrays."""
    from verigan.reach.cells import ControlTable, Grid, Partition

    part = Partition.from_grid(Grid(*problem.edges()))
    a = arrays
    return ControlTable(part, a["phi_min"], a["phi_max"], a["gap_min"], a["gap_max"], a["converged"])


def save_bounds(path, problem: Problem, arrays: dict, key: str) -> None:
    """Write `compute_bounds`'s arrays as a bounds ``.npz`` (`verigan.reach.cells.bounds_arrays`, the layout of
    ``verigan bounds``), the problem as its settings and the store key as their hash."""
    from verigan.reach.cells import Grid, bounds_arrays

    a = arrays
    cells = {**a, "n_splits_min": a["n_splits"][:, 0], "n_splits_max": a["n_splits"][:, 1]}
    settings = json.dumps(problem.to_dict(), sort_keys=True)
    write_npz_atomic(path, bounds_arrays(Grid(*problem.edges()), cells, settings=settings, settings_hash=key))
