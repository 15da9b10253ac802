"""Cells of the state space and the per-cell control bounds that drive reachability.

The state is (p, θ): crosstrack error p in metres, heading error θ in degrees. The paper covers it with a
uniform grid of cells (`Grid`, edges as written by ``verigan bounds``); adaptive refinement turns that grid
into a `Partition`, a list of axis-aligned cells of different sizes, each inside one base-grid cell. Every
cell carries sound control bounds φ_min ≤ φ ≤ φ_max (degrees) over all latent codes and states in it
(`ControlTable`), or NaN where they were not computed ("unknown": treated as failing by P1).

`load_bounds` is the one reader of the bounds ``.npz`` layout (keys ``p_edges``, ``theta_edges``, ``phi_min``,
``phi_max``, and optionally ``gap_min``, ``gap_max``, ``converged`` and settings).
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verigan._errors import InputError, StoreError
from verigan._typing import Array, BoolArray, IntArray

RUNWAY_HALF_WIDTH = 10.0
"""|p| beyond this (metres) is off the runway: the failure region of P1."""
RUNWAY_SAFE_LOWER = (-RUNWAY_HALF_WIDTH, -np.inf)
RUNWAY_SAFE_UPPER = (RUNWAY_HALF_WIDTH, np.inf)
"""The taxi's safe box (p m, θ deg): the runway, any heading (`Partition.failure`)."""


@dataclass(frozen=True, eq=False)
class Grid:
    """A rectilinear grid over (p, θ): cell ``[i_p, i_θ]`` lies between edges i_p, i_p + 1 and i_θ, i_θ + 1.

    Attributes:
        p_edges: (n_p + 1,) strictly increasing, metres.
        theta_edges: (n_θ + 1,) strictly increasing, degrees.
    """

    p_edges: Array
    theta_edges: Array

    @property
    def shape(self) -> tuple[int, int]:
        return (self.p_edges.size - 1, self.theta_edges.size - 1)

    @property
    def n_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    def cell_boxes(self) -> tuple[Array, Array]:
        """Lower and upper corners of every cell, (n_p·n_θ, 2) each, in C order (flat index i_p·n_θ + i_θ)."""
        lp, lt = np.meshgrid(self.p_edges[:-1], self.theta_edges[:-1], indexing="ij")
        up, ut = np.meshgrid(self.p_edges[1:], self.theta_edges[1:], indexing="ij")
        lower = np.stack([lp.ravel(), lt.ravel()], axis=1)
        upper = np.stack([up.ravel(), ut.ravel()], axis=1)
        return lower, upper

    @property
    def domain(self) -> tuple[Array, Array]:
        """The grid's outer box: lower (2,) and upper (2,), (p m, θ deg)."""
        return (
            np.array([self.p_edges[0], self.theta_edges[0]]),
            np.array([self.p_edges[-1], self.theta_edges[-1]]),
        )

    def index_ranges(self, lower: Array, upper: Array) -> tuple[IntArray, IntArray]:
        """Clamped index ranges of the grid cells a box touches, per dimension (the paper's overlap rule).

        A cell touches box ``[lower, upper]`` when, in each dimension, its lower edge is ≤ the box's upper end
        (or it is the first cell) and its upper edge is ≥ the box's lower end (or it is the last cell): closed
        intervals, so an edge exactly on a box end touches both cells, and boxes beyond the grid land in the
        edge cells (clamping), exactly as the kd-tree search of the paper's code (``get_overlapping_nodes``)
        does with the interior edges as splits.

        Arguments:
            lower, upper: (B, 2) finite boxes (p m, θ deg).

        Returns:
            lo, hi: (B, 2) int, inclusive cell-index ranges (i_p, i_θ); lo ≤ hi when lower ≤ upper.
        """
        lo = np.empty(lower.shape, dtype=np.int64)
        hi = np.empty(lower.shape, dtype=np.int64)
        for d, edges in enumerate((self.p_edges, self.theta_edges)):
            interior = edges[1:-1]
            lo[:, d] = np.searchsorted(interior, lower[:, d], side="left")
            hi[:, d] = np.searchsorted(interior, upper[:, d], side="right")
        return lo, hi


@dataclass(frozen=True, eq=False)
class Partition:
    """A partition of the grid's domain into axis-aligned cells, each inside one base-grid cell.

    Attributes:
        grid: the base grid (its domain is the partition's domain; it indexes candidates for overlap tests).
        lower, upper: (C, 2) cell corners (p m, θ deg).
        base: (C,) flat index of the base-grid cell each cell lies in.
    """

    grid: Grid
    lower: Array
    upper: Array
    base: IntArray

    @property
    def n_cells(self) -> int:
        return self.lower.shape[0]

    @classmethod
    def from_grid(cls, grid: Grid) -> Partition:
        """The unrefined partition: one cell per grid cell, in the grid's flat C order."""
        lower, upper = grid.cell_boxes()
        return cls(grid, lower, upper, np.arange(grid.n_cells, dtype=np.int64))

    def areas(self) -> Array:
        """(C,) cell areas in m·deg."""
        return np.prod(self.upper - self.lower, axis=1)

    def failure(self, safe_lower, safe_upper) -> BoolArray:
        """(C,) the failure cells of P1: those not inside the safe box ``[safe_lower, safe_upper]`` (2,)."""
        lo, hi = np.asarray(safe_lower, dtype=np.float64), np.asarray(safe_upper, dtype=np.float64)
        return np.asarray((self.lower < lo).any(axis=1) | (self.upper > hi).any(axis=1), dtype=bool)

    def off_runway(self) -> BoolArray:
        """(C,) cells reaching past the runway: p_min < −10 or p_max > 10 (the paper's failure cells, the
        taxi's `failure` set)."""
        return self.failure(RUNWAY_SAFE_LOWER, RUNWAY_SAFE_UPPER)


@dataclass(frozen=True, eq=False)
class ControlTable:
    """Per-cell control bounds over a partition, as read from a bounds file or computed by refinement.

    Attributes:
        partition: the cells.
        phi_min, phi_max: (C,) steering bounds in degrees; sound (φ_min ≤ every φ over the cell); NaN = not
            computed.
        gap_min, gap_max: (C,) certified optimality gaps of those bounds (NaN where unknown), degrees.
        converged: (C,) whether the bound search converged to tolerance (informative; the bounds are sound
            anyway).
    """

    partition: Partition
    phi_min: Array
    phi_max: Array
    gap_min: Array
    gap_max: Array
    converged: BoolArray

    def unknown(self) -> BoolArray:
        """(C,) cells without usable bounds (NaN or infinite): failing in P1, reaching everywhere in P2."""
        return ~(np.isfinite(self.phi_min) & np.isfinite(self.phi_max))


@dataclass(frozen=True, eq=False)
class BoundsFile:
    """A validated bounds file: the grid, its control table and the settings it was written with."""

    grid: Grid
    table: ControlTable
    settings: dict


REQUIRED_KEYS = ("p_edges", "theta_edges", "phi_min", "phi_max")
OPTIONAL_CELL_KEYS = ("gap_min", "gap_max", "converged")
CELL_KEYS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits_min", "n_splits_max")
"""The per-cell arrays of a bounds file, (n_p, n_θ) each."""


def bounds_arrays(grid: Grid, cells: dict, *, settings: str, settings_hash: str) -> dict:
    """The arrays of a bounds ``.npz``, the layout `load_bounds` reads: the grid's edges, the `CELL_KEYS` of
    ``cells`` (flat C order or (n_p, n_θ), as given), the settings (JSON) and their hash. The one writer of
    that layout (``verigan bounds`` and ``verigan run``)."""
    return {
        "p_edges": grid.p_edges,
        "theta_edges": grid.theta_edges,
        **{k: np.asarray(cells[k]).reshape(grid.shape) for k in CELL_KEYS},
        "settings": np.array(settings),
        "settings_hash": np.array(settings_hash),
    }


def load_bounds(path) -> BoundsFile:
    """Read and validate a bounds ``.npz`` (written by ``verigan bounds``); the only reader of that layout.

    Arrays ``phi_min``, ``phi_max`` (and ``gap_min``, ``gap_max``, ``converged`` when present) are (n_p, n_θ),
    indexed ``[i_p, i_θ]``; they are flattened to the partition's C order. Non-finite φ bounds mark unknown
    cells.

    Raises:
        InputError: the file does not exist.
        StoreError: not a readable npz, a key missing, wrong shapes or dtypes, edges not strictly increasing
            or not finite, or phi_min > phi_max in some cell; the message names the file and the problem.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    try:
        with open(path, "rb") as f:
            loaded = np.load(f, allow_pickle=False)
            if not isinstance(loaded, np.lib.npyio.NpzFile):
                raise StoreError(f"{path}: a single .npy array, not an .npz bounds file (written by `verigan bounds`)")
            with loaded as data:
                arrays = {}
                for key in data.files:
                    try:
                        value = data[key]
                    except ValueError as e:  # e.g. a pickled object array
                        if key in REQUIRED_KEYS + OPTIONAL_CELL_KEYS:
                            raise StoreError(f"{path}: {key} is not a plain numeric array ({e})") from None
                        continue
                    if not isinstance(value, np.ndarray):  # a member that is not .npy data: its raw bytes
                        if key in REQUIRED_KEYS + OPTIONAL_CELL_KEYS:
                            raise StoreError(f"{path}: {key} is not a .npy array in the archive")
                        continue
                    arrays[key] = value
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as e:
        raise StoreError(f"{path}: not a readable .npz bounds file ({e})") from None
    missing = [key for key in REQUIRED_KEYS if key not in arrays]
    if missing:
        raise StoreError(
            f"{path}: missing key(s) {', '.join(missing)} (a bounds file has {', '.join(REQUIRED_KEYS)})",
            hint="write it with `verigan bounds`",
        )
    edges = {}
    for key in ("p_edges", "theta_edges"):
        edge = _numeric(path, key, arrays[key])
        if edge.ndim != 1 or edge.size < 2:
            raise StoreError(f"{path}: {key} has shape {edge.shape}, expected (n + 1,) with n ≥ 1")
        if not np.isfinite(edge).all():
            raise StoreError(f"{path}: {key} contains NaN or infinite values")
        if not (np.diff(edge) > 0).all():
            k = int(np.argmin(np.diff(edge) > 0))
            raise StoreError(
                f"{path}: {key} is not strictly increasing (edge {k}: {float(edge[k])!r} then {float(edge[k + 1])!r})"
            )
        edges[key] = edge
    grid = Grid(edges["p_edges"], edges["theta_edges"])
    cells = {}
    for key in ("phi_min", "phi_max", "gap_min", "gap_max", "converged"):
        if key not in arrays:
            continue
        a = arrays[key]
        if a.shape != grid.shape:
            raise StoreError(
                f"{path}: {key} has shape {a.shape}, expected {grid.shape} (n_p, n_θ) from p_edges and theta_edges"
            )
        if key == "converged":
            if not (a.dtype == np.bool_ or (np.issubdtype(a.dtype, np.integer) and np.isin(a, (0, 1)).all())):
                raise StoreError(f"{path}: converged has dtype {a.dtype}, expected bool")
            cells[key] = a.ravel().astype(bool)
        else:
            cells[key] = _numeric(path, key, a).ravel()
    lo, hi = cells["phi_min"], cells["phi_max"]
    both = np.isfinite(lo) & np.isfinite(hi)
    bad = both & (lo > hi)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        i_p, i_t = divmod(k, grid.shape[1])
        raise StoreError(f"{path}: phi_min > phi_max in cell [{i_p}, {i_t}] ({float(lo[k])!r} > {float(hi[k])!r})")
    n = grid.n_cells
    table = ControlTable(
        Partition.from_grid(grid),
        lo,
        hi,
        cells.get("gap_min", np.full(n, np.nan)),
        cells.get("gap_max", np.full(n, np.nan)),
        cells.get("converged", np.zeros(n, dtype=bool)),
    )
    settings = {k: v for k, v in arrays.items() if k not in REQUIRED_KEYS + OPTIONAL_CELL_KEYS}
    return BoundsFile(grid, table, settings)


def _numeric(path: Path, key: str, a: np.ndarray) -> Array:
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise StoreError(f"{path}: {key} has dtype {a.dtype}, expected a float array")
    return np.asarray(a, dtype=np.float64)
