"""Per-cell control bounds: certified min and max of φ over each cell × latent box (the paper's step 4)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from verigan._errors import InputError
from verigan._parallel import in_processes
from verigan._parallel import spans as chunk_spans
from verigan._typing import Array, BoolArray, IntArray
from verigan.networks.network import Network
from verigan.optimize.bab import OptimizeResult, maximize
from verigan.optimize.search import Search, search_of


@dataclass(frozen=True)
class ControlBounds:
    """Sound control bounds per cell, degrees: ``phi_min <= φ(z, s) <= phi_max`` on cell × latent box.

    ``gap_min``/``gap_max`` are the distances from each bound to the best attained value (``0 <= gap``);
    ``converged`` is true when both gaps are within the tolerance. ``argmin``/``argmax`` are the attained
    points ``(z1, z2, p, θ)``; ``n_splits`` ``(C, 2)`` the bisections spent on (min, max).
    """

    phi_min: Array
    phi_max: Array
    gap_min: Array
    gap_max: Array
    converged: BoolArray
    argmin: Array
    argmax: Array
    n_splits: IntArray


def cell_boxes(state_lower, state_upper, latent_bound: float) -> tuple[Array, Array]:
    """Input boxes ``(C, 4)`` = latent box ``[-b, b]^2`` × cell ``[p, θ]`` for state boxes ``(C, 2)``."""
    lo = np.asarray(state_lower, dtype=np.float64)
    hi = np.asarray(state_upper, dtype=np.float64)
    if lo.ndim != 2 or lo.shape[1] != 2 or lo.shape != hi.shape:
        raise InputError(f"cells must be (C, 2) lower and upper arrays of (p, θ), got {lo.shape} and {hi.shape}")
    if not latent_bound > 0:
        raise InputError(f"latent bound must be positive, got {latent_bound}")
    z = np.full((lo.shape[0], 2), float(latent_bound))
    return np.concatenate([-z, lo], axis=1), np.concatenate([z, hi], axis=1)


def control_bounds(
    network: Network,
    state_lower,
    state_upper,
    search: Search | None = None,
    *,
    latent_bound: float = 0.8,
    progress: Callable[[IntArray, ControlBounds], None] | None = None,
    workers: int = 1,
    chunk: int = 256,
    **overrides: Any,
) -> ControlBounds:
    """Certified ``[min, max]`` of φ over each cell, by batched branch and bound.

    Arguments:
        network: maps ``(z1, z2, p, θ)`` (physical units) to φ (degrees), one output.
        state_lower, state_upper: cells ``(C, 2)`` in ``(p m, θ deg)``.
        latent_bound: the latent box is ``[-latent_bound, latent_bound]^2`` (the paper: 0.8).
        search: the `Search` of every bound (default `Search()`; ``overrides`` change single fields of it).
        progress: called with ``(cells, ControlBounds)`` for groups of cells whose both bounds finished.
        workers: processes (each with one BLAS thread: on a small machine a multi-threaded BLAS mostly waits).
        chunk: cells per search: the cells are taken in consecutive chunks of ``chunk``, one after the other
            or in ``workers`` processes. Every bound's search is independent of the others' (each sub-box is
            bounded on its own), so the results depend neither on ``workers`` nor on ``chunk``.

    Returns:
        `ControlBounds` for every cell.
    """
    if network.n_inputs != 4 or network.n_outputs != 1:
        raise InputError(
            f"the control network must map (z1, z2, p, θ) to φ: got {network.n_inputs} inputs and "
            f"{network.n_outputs} outputs (give the control-law coefficients to fold two outputs into φ)"
        )
    search = search_of(search, overrides)
    if chunk < 1:
        raise InputError(f"chunk must be >= 1, got {chunk}")
    if workers > 1 or len(state_lower) > chunk:
        return _in_chunks(network, state_lower, state_upper, search, latent_bound, workers, chunk, progress)
    lo, hi = cell_boxes(state_lower, state_upper, latent_bound)
    n_cells = lo.shape[0]
    # problems 2i: minimise (maximise -φ), 2i + 1: maximise φ, so a cell's two bounds run side by side
    c = np.tile([[-1.0], [1.0]], (n_cells, 1))
    lo2, hi2 = np.repeat(lo, 2, axis=0), np.repeat(hi, 2, axis=0)

    half: dict[int, tuple] = {}
    on_finish = None
    if progress is not None:

        def on_finish(result: OptimizeResult):
            ready = []
            for j, i in enumerate(result.index):
                half[int(i)] = tuple(getattr(result, f)[j] for f in ("value", "bound", "point", "n_splits"))
                partner = int(i) ^ 1
                if partner in half:
                    ready.append(int(i) // 2)
            if ready:
                cells = np.array(sorted(ready))
                progress(cells, _assemble(cells, half, search.tol))
                for cell in cells:
                    del half[2 * cell], half[2 * cell + 1]

    result = maximize(network, lo2, hi2, c, search, on_finish=on_finish)
    everything = {
        int(i): (result.value[j], result.bound[j], result.point[j], result.n_splits[j])
        for j, i in enumerate(result.index)
    }
    return _assemble(np.arange(n_cells), everything, search.tol)


def _assemble(cells: IntArray, halves: dict[int, tuple], tol: float) -> ControlBounds:
    lo_value, lo_bound, lo_point, lo_splits = zip(*(halves[2 * c] for c in cells), strict=True)
    hi_value, hi_bound, hi_point, hi_splits = zip(*(halves[2 * c + 1] for c in cells), strict=True)
    # the min problem maximised -φ: its bound is -phi_min and its value is -(best attained φ)
    phi_min = -np.array(lo_bound)
    phi_max = np.array(hi_bound)
    gap_min = np.array(lo_bound) - np.array(lo_value)
    gap_max = phi_max - np.array(hi_value)
    return ControlBounds(
        phi_min=phi_min,
        phi_max=phi_max,
        gap_min=gap_min,
        gap_max=gap_max,
        converged=(gap_min <= tol) & (gap_max <= tol),
        argmin=np.array(lo_point),
        argmax=np.array(hi_point),
        n_splits=np.stack([np.array(lo_splits), np.array(hi_splits)], axis=1),
    )


def _chunk_job(args) -> ControlBounds:
    network, lower, upper, search, latent_bound = args
    return control_bounds(network, lower, upper, search, latent_bound=latent_bound, chunk=max(1, len(lower)))


def _in_chunks(network, state_lower, state_upper, search, latent_bound, workers, chunk, progress) -> ControlBounds:
    """`control_bounds` on consecutive chunks of ``chunk`` cells, one independent call each (in ``workers``
    spawned processes, or here one after the other with progress cell by cell), assembled in order. The
    chunks do not depend on ``workers``, so neither do the results."""
    state_lower, state_upper = np.asarray(state_lower, dtype=np.float64), np.asarray(state_upper, dtype=np.float64)
    cell_boxes(state_lower, state_upper, latent_bound)  # validate here, not in a worker
    n = state_lower.shape[0]
    spans = [np.arange(n)[sl] for sl in chunk_spans(n, chunk)]
    parts: dict[int, ControlBounds] = {}
    if workers == 1:
        for k, sp in enumerate(spans):
            report = None if progress is None else (lambda cells, part, sp=sp: progress(sp[cells], part))
            parts[k] = control_bounds(
                network, state_lower[sp], state_upper[sp], search, latent_bound=latent_bound, chunk=sp.size,
                progress=report,
            )  # fmt: skip
    else:
        jobs = [(network, state_lower[sp], state_upper[sp], search, latent_bound) for sp in spans]
        for k, part in in_processes(_chunk_job, jobs, workers):
            parts[k] = part
            if progress is not None:
                progress(spans[k], part)
    ordered = [parts[k] for k in range(len(spans))]
    return ControlBounds(
        *(np.concatenate([getattr(p, f) for p in ordered]) for f in ControlBounds.__dataclass_fields__)
    )
