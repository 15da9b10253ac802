"""Observation datasets on disk: X-Plane PNG folders with ``labels.csv``, the VerifyGAN HDF5 layout, state
CSVs.

Every reader hands back validated arrays — images float32 (N, 8, 16) in TinyTaxiNet's input convention, states
float64 (N, 3) rows (p m, θ deg, downtrack m) — or raises `InputError` naming the file and the problem.

**HDF5 layout** (the original VerifyGAN data files, written from Julia): dataset ``X_train`` holds the states,
rows (p, θ, downtrack), and ``y_train`` the 8×16 images. Julia stores arrays column-major, so h5py sees a
Julia-written file transposed: ``X_train`` (3, N) and ``y_train`` (16, 8, N). `read_h5` accepts both
orientations — (N, 3) / (N, 8, 16) as numpy writes them, (3, N) / (16, 8, N) as Julia does — when one
orientation fits both datasets with the same N (a 3×3 ``X_train`` or 16 images are decided by the other
dataset); otherwise it refuses the file. `write_h5` writes the numpy orientation.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from verigan._errors import InputError, read_text
from verigan.observations import preprocess as pp

LABEL_COLUMNS = {
    "p": "distance_to_centerline_meters",
    "theta": "heading_error_degrees",
    "downtrack": "downtrack_position_meters",
}
"""The columns of an X-Plane ``labels.csv`` that give the state (p m, θ deg, downtrack m)."""
STATE_COLUMNS = ("p", "theta", "downtrack")
"""Columns of a states CSV (`read_states_csv`), metres, degrees, metres."""

PAPER_P_RANGE = (-11.0, 11.0)
PAPER_THETA_RANGE = (-30.0, 30.0)
PAPER_DOWNTRACK_RANGE = (322.0, 522.0)
"""The paper's GAN training data: uniform crosstrack (m), heading (deg) and downtrack (m) over a clean
stretch."""


def sample_states(
    n: int,
    seed: int | np.random.Generator | None,
    downtrack: tuple[float, float] = PAPER_DOWNTRACK_RANGE,
    p: tuple[float, float] = PAPER_P_RANGE,
    theta: tuple[float, float] = PAPER_THETA_RANGE,
) -> np.ndarray:
    """The paper's state sampling: p ~ U[p], θ ~ U[theta] (deg), downtrack ~ U[downtrack] (m) → float64 (n,
    3)."""
    if n < 0:
        raise InputError(f"n = {n}: the number of states must be ≥ 0")
    for name, (lo, hi) in (("p", p), ("theta", theta), ("downtrack", downtrack)):
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise InputError(f"{name} range ({lo}, {hi}) must be finite with low ≤ high")
    rng = np.random.default_rng(seed)
    lower = np.array([p[0], theta[0], downtrack[0]])
    upper = np.array([p[1], theta[1], downtrack[1]])
    return lower + (upper - lower) * rng.random((n, 3))


def read_xplane_folder(path) -> tuple[np.ndarray, np.ndarray]:
    """Read an X-Plane PNG folder with ``labels.csv`` and preprocess every image for TinyTaxiNet.

    Arguments: ``path`` a folder holding ``labels.csv`` (columns ``image_filename`` and `LABEL_COLUMNS`) and
    the PNGs it names: 1720×960 or 430×240 RGB grabs, or 360×200 captures (which skip the row cut). Returns
    (images float32 (N, 8, 16), states float64 (N, 3) rows (p m, θ deg, downtrack m)).
    """
    captures, states = read_xplane_captures(path)
    return pp.from_capture(captures), states


def read_xplane_captures(path) -> tuple[np.ndarray, np.ndarray]:
    """Like `read_xplane_folder`, but stop at the 360×200 grayscale capture: (uint8 (N, 200, 360), states (N,
    3))."""
    from PIL import Image, UnidentifiedImageError

    folder = Path(path)
    labels = folder / "labels.csv"
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    if not labels.is_file():
        raise InputError(f"{folder}: no labels.csv in the folder")
    rows = _read_csv_rows(labels, ["image_filename", *LABEL_COLUMNS.values()])
    images, states = [], []
    allowed = {*pp.SCREENSHOT_SIZES, pp.CAPTURE_SIZE}
    for line, row in rows:
        file = folder / row["image_filename"]
        try:
            with Image.open(file) as im:
                rgb = np.asarray(im.convert("RGB"))
        except FileNotFoundError:
            raise InputError(f"{labels}, line {line}: image {file.name} not found") from None
        except (UnidentifiedImageError, OSError) as e:
            raise InputError(f"{file}: not a readable image ({e})") from None
        size = (rgb.shape[1], rgb.shape[0])
        if size not in allowed:
            sizes = ", ".join(f"{w}×{h}" for w, h in sorted(allowed))
            raise InputError(f"{file}: size {size[0]}×{size[1]}, expected one of {sizes}")
        images.append(pp.capture_from_screenshot(rgb))
        states.append([_number(labels, line, row, LABEL_COLUMNS[k]) for k in STATE_COLUMNS])
    if not images:
        raise InputError(f"{labels}: no images listed")
    return np.stack(images), np.asarray(states, dtype=np.float64)


def read_h5(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a VerifyGAN HDF5 data file → (states float64 (N, 3), images float32 (N, 8, 16)).

    Accepts the numpy orientation ((N, 3), (N, 8, 16)) and the Julia one ((3, N), (16, 8, N)); see the module
    docstring. Missing file, not HDF5, missing dataset, wrong or inconsistent shapes, NaN → `InputError`.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        handle = h5py.File(path, "r")
    except OSError as e:
        raise InputError(f"{path}: not an HDF5 file ({e})") from None
    with handle:
        arrays = {}
        for name in ("X_train", "y_train"):
            if name not in handle or not isinstance(handle[name], h5py.Dataset):
                raise InputError(f"{path}: no dataset {name!r} (found: {', '.join(sorted(handle)) or 'none'})")
            data = handle[name]
            if not np.issubdtype(data.dtype, np.number):
                raise InputError(f"{path}: dataset {name!r} has dtype {data.dtype}, expected numbers")
            arrays[name] = np.asarray(data[()], dtype=np.float64)
    x, y = arrays["X_train"], arrays["y_train"]
    orientation = _orientation(path, x, y)
    rows, cols = pp.OBSERVATION_SHAPE
    if orientation == "julia":
        states = x.T.copy()
        images = y.transpose(2, 1, 0).copy()  # Julia's (N, 8, 16), column-major, reads as (16, 8, N)
    else:
        states, images = x, y
    if states.shape[0] != images.shape[0]:
        raise InputError(f"{path}: X_train has {states.shape[0]} states but y_train {images.shape[0]} images")
    for name, a in (("X_train", states), ("y_train", images)):
        if not np.isfinite(a).all():
            raise InputError(f"{path}: dataset {name!r} contains NaN or infinite values")
    return states, images.astype(np.float32)


def _orientation(path: Path, x: np.ndarray, y: np.ndarray) -> str:
    """'numpy' ((N, 3), (N, 8, 16)) or 'julia' ((3, N), (16, 8, N)); refuse shapes that fit neither or
    both."""
    rows, cols = pp.OBSERVATION_SHAPE
    x_fits = {"numpy": x.ndim == 2 and x.shape[1] == 3, "julia": x.ndim == 2 and x.shape[0] == 3}
    y_fits = {
        "numpy": y.ndim == 3 and y.shape[1:] == (rows, cols),
        "julia": y.ndim == 3 and y.shape[:2] == (cols, rows),
    }
    if not any(x_fits.values()):
        raise InputError(f"{path}: X_train has shape {x.shape}, expected (N, 3) or Julia's (3, N)")
    if not any(y_fits.values()):
        raise InputError(f"{path}: y_train has shape {y.shape}, expected (N, 8, 16) or Julia's (16, 8, N)")
    both = [o for o in ("numpy", "julia") if x_fits[o] and y_fits[o]]
    if not both:
        raise InputError(
            f"{path}: X_train {x.shape} and y_train {y.shape} are in different orientations "
            "(expected (N, 3) with (N, 8, 16), or Julia's (3, N) with (16, 8, N))"
        )
    if len(both) == 2:
        n_numpy, n_julia = (x.shape[0], y.shape[0]), (x.shape[1], y.shape[2])
        consistent = [o for o, (a, b) in (("numpy", n_numpy), ("julia", n_julia)) if a == b]
        if len(consistent) != 1:
            raise InputError(f"{path}: X_train {x.shape} and y_train {y.shape}: the orientation is ambiguous")
        return consistent[0]
    return both[0]


RENDERER_ATTRIBUTE = "renderer_params_sha256"
"""HDF5 file attribute: sha256 of the renderer parameter file the images were rendered with."""


def write_h5(path, states, images, *, renderer_sha256: str | None = None) -> None:
    """Write states float64 (N, 3) (p m, θ deg, downtrack m) and images (N, 8, 16) as ``X_train`` /
    ``y_train``; ``renderer_sha256`` (renders only) goes in the file's `RENDERER_ATTRIBUTE`."""
    import h5py

    states = np.asarray(states, dtype=np.float64)
    images = np.asarray(images, dtype=np.float32)
    if states.ndim != 2 or states.shape[1] != 3:
        raise InputError(f"{path}: states have shape {states.shape}, expected (N, 3)")
    if images.shape != (states.shape[0], *pp.OBSERVATION_SHAPE):
        raise InputError(f"{path}: images have shape {images.shape}, expected ({states.shape[0]}, 8, 16)")
    try:
        with h5py.File(path, "w") as f:
            f.create_dataset("X_train", data=states)
            f.create_dataset("y_train", data=images)
            if renderer_sha256 is not None:
                f.attrs[RENDERER_ATTRIBUTE] = renderer_sha256
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e})") from None


def read_renderer_sha256(path) -> str | None:
    """The renderer parameters' sha256 a `write_h5` file names, or None (other files, e.g. VerifyGAN's)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            value = f.attrs.get(RENDERER_ATTRIBUTE)
    except OSError as e:
        raise InputError(f"{path}: not an HDF5 file ({e})") from None
    return None if value is None else str(value)


def read_states_csv(path) -> np.ndarray:
    """Read a CSV with header columns ``p,theta,downtrack`` (m, deg, m; others ignored) → float64 (N, 3)."""
    path = Path(path)
    rows = _read_csv_rows(path, list(STATE_COLUMNS))
    states = np.array([[_number(path, line, row, k) for k in STATE_COLUMNS] for line, row in rows], dtype=np.float64)
    return states.reshape(-1, 3)


def _read_csv_rows(path: Path, required: list[str]) -> list[tuple[int, dict]]:
    reader = csv.DictReader(read_text(path, "CSV text").splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header) or 'empty'})")
    reader.fieldnames = header
    return [(i, row) for i, row in enumerate(reader, start=2)]


def _number(path: Path, line: int, row: dict, column: str) -> float:
    text = row.get(column)
    try:
        value = float(text if text is not None else "")  # a short row: None
    except (TypeError, ValueError):
        raise InputError(f"{path}, line {line}: column {column} = {text!r} is not a number") from None
    if not np.isfinite(value):
        raise InputError(f"{path}, line {line}: column {column} is NaN or infinite")
    return value
