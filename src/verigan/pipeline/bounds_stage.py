"""The control-bounds stage: per-cell certified [φ_min, φ_max] of the problem's grid, the one route of ``verigan
run``, ``verigan bounds`` and ``verigan reach --network``.

`compute_bounds` asks a `verigan.pipeline.box_bounds.StoredBounds` for the grid's cells (flat C order), in
chunks of ``settings.chunk_size``: cells already in the store are reused, the others computed and stored chunk
by chunk, so a resumed, multi-process or Ray run gives exactly the results of one uninterrupted process. The
bounds file (`save_bounds`) is written as cells finish.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from verigan._errors import StoreError
from verigan.pipeline.box_bounds import FIELDS, StoredBounds, empty
from verigan.pipeline.problem import Problem
from verigan.pipeline.store import Progress, key_of, no_progress, write_npz_atomic

if TYPE_CHECKING:
    from verigan.reach.cells import ControlTable


@dataclass(frozen=True, eq=False)
class BoundsResult:
    """What the control-bounds stage gives: the grid's control table and how it was found.

    Attributes:
        table: the `verigan.reach.cells.ControlTable` of the grid (flat C order; NaN bounds where unknown).
        n_splits: (C, 2) branch-and-bound splits of each cell's (min, max) bound.
        key: the store key (`verigan.pipeline.box_bounds.bounds_key`); settings_hash: the bounds file's
            (`file_key`). chunks, computed_chunks, reused_chunks: the stage's chunks of cells.
        found: cells asked for that were already in the store.
    """

    table: ControlTable
    n_splits: np.ndarray
    key: str
    settings_hash: str
    chunks: int
    computed_chunks: int
    reused_chunks: int
    found: int


def cells(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (C, 2) of the grid's cells, flat C order (i1 · n2 + i2)."""
    from verigan.reach.cells import Grid

    return Grid(*problem.edges()).cell_boxes()


BOUNDS_FILE_VERSION = 9
"""Version of a bounds file's settings hash (`file_key`); 9: the grid's edges and the store key of the bounds
(`verigan.pipeline.box_bounds.bounds_key`: the control network's weights, the latent box, the search)."""


def file_key(problem: Problem, boxes: StoredBounds) -> str:
    """The settings hash of a bounds file: what its cells depend on (the grid and the store key); not the
    chunking or the processes, which never change a result."""
    edges = [np.asarray(e).tolist() for e in problem.edges()]
    return key_of({"stage": "bounds-file", "version": BOUNDS_FILE_VERSION, "edges": edges}, boxes.key)


def compute_bounds(
    problem: Problem,
    boxes: StoredBounds,
    *,
    selection: tuple[slice, slice] | None = None,
    out=None,
    progress: Progress = no_progress,
) -> BoundsResult:
    """Per-cell control bounds of the problem's grid, or of the ``selection`` (index ranges of p and θ) of its
    cells, with ``boxes`` (`StoredBounds.of` the problem): stored cells are reused, the others computed and
    stored chunk by chunk. The table also holds every other cell of the grid that the store has.

    ``out``: the bounds file to write (`save_bounds`) now, every 2 s as cells finish, and at the end (also when
    interrupted). ``progress("bounds", done, total)`` counts the selected cells.
    """
    from verigan.reach.cells import Grid

    grid = Grid(*problem.edges())
    lower, upper = grid.cell_boxes()
    wanted = np.zeros(grid.shape, dtype=bool)
    wanted[selection or (slice(None), slice(None))] = True
    idx = np.flatnonzero(wanted)
    arrays = empty(grid.n_cells)
    have, stored = boxes.stored(lower, upper)
    for f in FIELDS:
        arrays[f][have] = stored[f]
    found = int(have[idx].sum())
    done, saved = [found], [time.monotonic()]
    progress("bounds", found, idx.size)
    chunks = [0, 0]
    key, settings_hash = boxes.key, file_key(problem, boxes)

    def result() -> BoundsResult:
        table = control_table(problem, arrays)
        n, computed = chunks
        return BoundsResult(table, arrays["n_splits"], key, settings_hash, n, computed, n - computed, found)

    def on_done(rows, part) -> None:
        cells = idx[rows]
        for f in FIELDS:
            arrays[f][cells] = part[f]
        done[0] += int((~have[cells]).sum())
        have[cells] = True
        progress("bounds", done[0], idx.size)
        if out is not None and time.monotonic() - saved[0] > 2.0:
            save_bounds(out, problem, result())
            saved[0] = time.monotonic()

    if out is not None:
        save_bounds(out, problem, result())
    try:
        b = boxes.bound(lower[idx], upper[idx], on_done)
        chunks[:] = [b.chunks, b.computed_chunks]
    finally:
        if out is not None:  # an interrupted run's file keeps every cell finished so far
            save_bounds(out, problem, result())
    return result()


def control_table(problem: Problem, arrays: dict) -> ControlTable:
    """The `verigan.reach.cells.ControlTable` of the grid from the `StoredBounds` fields of its cells."""
    from verigan.reach.cells import ControlTable, Grid, Partition

    part = Partition.from_grid(Grid(*problem.edges()))
    a = arrays
    return ControlTable(part, a["phi_min"], a["phi_max"], a["gap_min"], a["gap_max"], a["converged"])


def save_bounds(path, problem: Problem, result: BoundsResult) -> None:
    """Write a `BoundsResult` as a bounds ``.npz`` (`verigan.reach.cells.bounds_arrays`, the layout of
    ``verigan bounds``), the problem as its settings and `file_key` as their hash."""
    from verigan.reach.cells import Grid, bounds_arrays

    t = result.table
    cells = {k: getattr(t, k) for k in FIELDS[:5]}
    cells.update(n_splits_min=result.n_splits[:, 0], n_splits_max=result.n_splits[:, 1])
    settings = json.dumps({**problem.to_dict(), "bounds_version": BOUNDS_FILE_VERSION}, sort_keys=True)
    grid = Grid(*problem.edges())
    write_npz_atomic(path, bounds_arrays(grid, cells, settings=settings, settings_hash=result.settings_hash))


def refuse_other_settings(path, settings_hash: str) -> None:
    """Refuse (one line) to overwrite an existing bounds file written with other settings."""
    from pathlib import Path

    from verigan.reach.cells import load_bounds

    if not Path(path).exists():
        return
    previous = load_bounds(path)
    stored = previous.settings.get("settings_hash")
    if stored is not None and str(stored) == settings_hash:
        return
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
