"""Fit the renderer's free camera and scene parameters to real X-Plane frames, in two stages.

1. **Geometry from the paint** (`fit_geometry`): the camera (lateral and forward offset, height, yaw, pitch,
   roll, field of view) and the runway width. Objective `geometry_error`: a symmetric, capped distance in
   pixels between the real frames' bright paint pixels (`paint_mask`) and the modelled edge lines and
   centreline at the labelled states. Line positions pin the geometry far better than 8×16 blocks do.
2. **Appearance** (`fit_appearance`): gray levels, paint blur, centreline width and phase, haze, tyre-mark
   strength, spread and broad rubber haze, image noise. Objective `appearance_error`: `pixel_error`, the mean
   squared difference between the real 8×16 TinyTaxiNet inputs and the renders at the same labelled states,
   plus `profile_error`, the mean squared difference (gray levels / 255) of the mean capture brightness across
   the runway (`lateral_profile`: near-range pixels binned by their lateral ground coordinate). The 8×16
   brightest-16 blocks alone cannot tell a bright shoulder from a wide edge line, nor a broad rubber haze from
   brighter asphalt; the profile, at capture resolution, can. Renders with the per-image nuisance off (gain,
   offset and tyre-strength spread 0; the noise texture kept, since it shifts the brightest-16 block means) and
   one fixed seed, so that the objective is a deterministic function of the parameters.

Optimiser for both: scipy's Nelder–Mead (adaptive), each parameter scaled by a typical step (`GEOMETRY`,
`APPEARANCE`), the initial simplex one step along each. Nelder–Mead only refines: start it from a measured
camera (``scripts/calibrate_renderer.py`` does, and documents the measurement).

Held-out check: the frames are split by trajectory — ``..._clear_1_*`` fits, ``..._clear_2_*`` is only
reported — so the fit is not judged on the images it saw.

``python -m verigan.observations.calibrate FOLDER --start START.json --out PARAMS.json`` runs both stages (a
few minutes on 2 cores; use ``nice``). The `main` here is a script at the edge: it reads files and prints.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from verigan.observations import datasets, preprocess, render

LIMITS: dict[str, tuple[float, float]] = {
    "cam_height": (0.3, 10.0),
    "haze_distance": (50.0, 1e5),
    "hfov": (20.0, 120.0),
    "center_width": (0.05, 3.0),
    "noise_sd": (0.0, 40.0),
    "tyre_heavy": (0.0, 1.0),
    "tyre_spread": (0.2, 15.0),
    "runway_width": (10.0, 80.0),
    "paint_blur": (0.0, 2.0),
    "tyre_broad": (0.0, 5.0),
    "tyre_broad_spread": (1.0, 30.0),
    "noise_blur": (0.0, 4.0),
}
"""Box the optimiser's values are clipped to (physical sense; Nelder–Mead is unconstrained)."""
FIT_SEED = 0


GEOMETRY: dict[str, float] = {
    "cam_lateral": 0.5,
    "cam_forward": 1.0,
    "cam_height": 0.2,
    "cam_pitch": 0.5,
    "cam_yaw": 0.5,
    "cam_roll": 0.5,
    "hfov": 2.0,
    "runway_width": 1.0,
}
"""Stage 1 (geometry from the paint): the camera and runway width, and their typical steps."""
APPEARANCE: dict[str, float] = {
    "center_width": 0.2,
    "dash_phase": 3.0,
    "asphalt": 8.0,
    "paint": 10.0,
    "paint_blur": 0.1,
    "shoulder": 8.0,
    "grass": 8.0,
    "haze": 10.0,
    "haze_distance": 300.0,
    "tyre_heavy": 0.08,
    "tyre_spread": 0.8,
    "tyre_offset": 0.8,
    "tyre_broad": 0.15,
    "tyre_broad_spread": 1.5,
    "noise_sd": 2.0,
    "noise_blur": 0.5,
}
"""Stage 2 (8×16 pixel error): gray levels, marks and noise, geometry fixed."""
PAINT_CONTRAST = 28.0
"""A capture pixel is paint when it exceeds its row's median by this many gray levels (and is above 165)."""
VIEW_ROWS = (6, 136)
VIEW_COLS = (62, 360)
"""The part of the capture the geometry stage looks at (the crop, less the engine nacelle), pixels."""
CAP_PIXELS = 40.0
"""Distances beyond this many pixels count as this (robust to unmodelled bright things)."""


def paint_mask(capture: np.ndarray) -> np.ndarray:
    """Bright paint pixels of a uint8 (200, 360) capture (edge lines, visible dashes): bool (200, 360)."""
    c = capture.astype(np.float64)
    background = np.median(c[:, VIEW_COLS[0] :], axis=1, keepdims=True)
    mask = (c - background > PAINT_CONTRAST) & (c > 165)
    outside = np.ones_like(mask)
    outside[VIEW_ROWS[0] : VIEW_ROWS[1], VIEW_COLS[0] : VIEW_COLS[1]] = False
    mask[outside] = False
    return mask


def geometry_error(params: render.RendererParams, states: np.ndarray, masks: np.ndarray, distances) -> float:
    """Symmetric, capped line-distance error (mean pixels) between the real paint and the modelled lines.

    Forward: each real paint pixel is cast to the ground; its lateral distance to the nearest edge line or the
    centreline, converted to pixels at its range. Reverse: points along the modelled edge lines are projected
    into the capture; the distance (pixels) to the nearest real paint pixel is read from ``distances`` (the
    distance transforms of ``masks``). Both capped at `CAP_PIXELS`, averaged, summed.
    """
    from scipy.ndimage import map_coordinates

    edge = params.runway_width / 2 - params.edge_line_width / 2
    focal = (render.FULL_FRAME[0] / 2) / np.tan(np.radians(params.hfov) / 2) * 360 / 430
    forward, reverse = [], []
    along = params.cam_forward + np.geomspace(4.0, 600.0, 120)
    for state, mask, dist in zip(states, masks, distances, strict=True):
        p, theta = state[0], np.radians(state[1])  # the lines do not depend on downtrack
        s, c = np.sin(theta), np.cos(theta)
        rows, cols = np.nonzero(mask)
        x, y, hits = render.ground_points(params, rows + 0.5, cols + 0.5)
        u = -p - x * s + y * c
        d = np.minimum(np.abs(np.abs(u) - edge), np.abs(u))
        px = np.where(hits, d * focal / np.maximum(np.hypot(x, y), 1.0), CAP_PIXELS)
        forward.append(np.minimum(px, CAP_PIXELS))
        for side in (-1.0, 1.0):
            du = side * edge + p
            dv = along - params.cam_forward  # points ahead of the aircraft, along the runway
            gx = -du * s + dv * c
            gy = du * c + dv * s
            r, col, front = render.project(params, gx, gy)
            inside = front & (r >= VIEW_ROWS[0]) & (r < VIEW_ROWS[1]) & (col >= VIEW_COLS[0]) & (col < VIEW_COLS[1])
            if inside.any():
                value = map_coordinates(dist, [r[inside] - 0.5, col[inside] - 0.5], order=1, mode="nearest")
                reverse.append(np.minimum(value, CAP_PIXELS))
    f = np.concatenate(forward) if forward else np.zeros(1)
    r = np.concatenate(reverse) if reverse else np.full(1, CAP_PIXELS)
    return float(np.mean(f) + np.mean(r))


def fit_geometry(states, captures, start, *, maxiter=600, log=print) -> render.RendererParams:
    """Stage 1: minimise `geometry_error` over `GEOMETRY` (Nelder–Mead) from ``start``."""
    from scipy.ndimage import distance_transform_edt

    masks = np.stack([paint_mask(c) for c in captures])
    distances = [distance_transform_edt(~m) for m in masks]
    return _nelder_mead(lambda p: geometry_error(p, states, masks, distances), start, GEOMETRY, maxiter, log)


def _nelder_mead(error, start, free, maxiter, log):
    from scipy.optimize import minimize

    names = list(free)
    scale = np.array([free[k] for k in names])
    x0 = np.array([getattr(start, k) for k in names]) / scale
    evaluations = [0]

    def unpack(x):
        values = dict(zip(names, (x * scale).tolist(), strict=True))
        for name, (low, high) in LIMITS.items():
            if name in values:
                values[name] = float(np.clip(values[name], low, high))
        return replace(start, **values)

    def f(x):
        evaluations[0] += 1
        err = error(unpack(x))
        if evaluations[0] % 100 == 0:
            log(f"  evaluation {evaluations[0]}: error {err:.5f}")
        return err

    simplex = np.vstack([x0, x0 + np.eye(len(x0))])  # one typical step along each parameter
    options = {"maxiter": maxiter, "adaptive": True, "xatol": 1e-3, "initial_simplex": simplex}
    result = minimize(f, x0, method="Nelder-Mead", options=options)
    return unpack(result.x)


def objective_params(params: render.RendererParams) -> render.RendererParams:
    """The parameters the objective renders with: nuisance spread off, except the noise texture."""
    return replace(params, gain_sd=0.0, offset_sd=0.0, tyre_sd=0.0)


def pixel_error(params: render.RendererParams, states: np.ndarray, images: np.ndarray) -> float:
    """Mean squared 8×16 difference between renders at ``states`` and the real ``images`` (N, 8, 16)."""
    rendered = render.render(states, seed=FIT_SEED, params=objective_params(params))
    return float(np.mean((rendered.astype(np.float64) - images) ** 2))


PROFILE_BINS = np.arange(-24.0, 24.01, 0.5)
"""Edges of the lateral bins of `lateral_profile`, metres (the runway, its edge lines and the grass beside)."""
PROFILE_RANGE = (5.0, 25.0)
"""Forward range of the ground points `lateral_profile` averages, metres (near enough to resolve the paint)."""
PROFILE_WEIGHT = 1.0
"""Weight of `profile_error` in `appearance_error`."""


def lateral_profile(params: render.RendererParams, captures: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Mean capture gray level across the runway: float64 (len(PROFILE_BINS) − 1,), NaN where a bin is empty.

    The pixels of the `VIEW_ROWS` × `VIEW_COLS` window whose rays meet the ground `PROFILE_RANGE` ahead are
    placed at their lateral runway coordinate u (from the labelled states and the camera of ``params``) and
    averaged per bin of `PROFILE_BINS`, over all ``captures`` (N, 200, 360).
    """
    rows, cols = np.mgrid[VIEW_ROWS[0] : VIEW_ROWS[1], VIEW_COLS[0] : VIEW_COLS[1]]
    x, y, hits = render.ground_points(params, rows + 0.5, cols + 0.5)
    near = hits & (x > PROFILE_RANGE[0]) & (x < PROFILE_RANGE[1])
    x, y = x[near], y[near]
    n_bins = len(PROFILE_BINS) - 1
    total, count = np.zeros(n_bins), np.zeros(n_bins)
    for capture, (p, theta, _) in zip(captures, states, strict=True):
        s, c = np.sin(np.radians(theta)), np.cos(np.radians(theta))
        index = np.digitize(-p - x * s + y * c, PROFILE_BINS) - 1
        inside = (index >= 0) & (index < n_bins)
        gray = capture[VIEW_ROWS[0] : VIEW_ROWS[1], VIEW_COLS[0] : VIEW_COLS[1]][near].astype(np.float64)
        total += np.bincount(index[inside], gray[inside], n_bins)
        count += np.bincount(index[inside], None, n_bins)
    return np.where(count > 50, total / np.maximum(count, 1), np.nan)


def profile_error(params: render.RendererParams, states: np.ndarray, target: np.ndarray) -> float:
    """Mean squared difference, in (gray levels / 255)², between the renders' `lateral_profile` at ``states``
    and ``target`` (the real captures' profile), over the bins both have."""
    captures = render.render_capture(states, seed=FIT_SEED, params=objective_params(params))
    diff = (lateral_profile(params, captures, states) - target) / 255.0
    return float(np.nanmean(diff**2))


def appearance_error(params, states, images, target) -> float:
    """Stage 2's objective: `pixel_error` + `PROFILE_WEIGHT` · `profile_error`."""
    return pixel_error(params, states, images) + PROFILE_WEIGHT * profile_error(params, states, target)


def fit_appearance(states, images, start, *, captures=None, maxiter=400, log=print) -> render.RendererParams:
    """Stage 2: minimise `appearance_error` over `APPEARANCE` (Nelder–Mead) from ``start``, geometry fixed.

    Without ``captures`` (the real (N, 200, 360) captures) the profile term is left out: `pixel_error` only.
    """
    if captures is None:
        return _nelder_mead(lambda p: pixel_error(p, states, images), start, APPEARANCE, maxiter, log)
    target = lateral_profile(start, captures, states)
    return _nelder_mead(lambda p: appearance_error(p, states, images, target), start, APPEARANCE, maxiter, log)


def evaluate(params, states, images, network=None) -> dict:
    """Pixel error (mean absolute, 8×16) and, given TinyTaxiNet, its MAE on the real and rendered images.

    ``network`` is anything with ``evaluate((N, 128)) → (N, 2)`` (p̂ m, θ̂ deg); observations imports no
    network.
    """
    rendered = render.render(states, seed=FIT_SEED, params=params)
    out = {"pixel_mae": float(np.mean(np.abs(rendered - images)))}
    if network is not None:
        for name, ims in (("real", images), ("rendered", rendered)):
            y = network.evaluate(ims.reshape(len(ims), -1).astype(np.float64))
            out[f"{name}_mae_p"] = float(np.mean(np.abs(y[:, 0] - states[:, 0])))
            out[f"{name}_mae_theta"] = float(np.mean(np.abs(y[:, 1] - states[:, 1])))
    return out


def split_by_run(folder: Path) -> np.ndarray:
    """Boolean mask over the rows of ``labels.csv``: True for the fitting run (``..._1_*``)."""
    import csv

    with open(folder / "labels.csv") as f:
        names = [row["image_filename"] for row in csv.DictReader(f)]
    return np.array(["_clear_1_" in n for n in names])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="X-Plane folder with labels.csv (../shared/xplane/smaller_ims)")
    parser.add_argument("--out", type=Path, required=True, help="where to write the fitted parameters (JSON)")
    parser.add_argument("--start", type=Path, default=None, help="start from these parameters (JSON)")
    parser.add_argument("--skip-geometry", action="store_true", help="keep the start's camera and runway width")
    parser.add_argument("--maxiter", type=int, default=600)
    args = parser.parse_args(argv)

    captures, states = datasets.read_xplane_captures(args.folder)
    images = preprocess.from_capture(captures)
    fit_rows = split_by_run(args.folder)
    if args.start is not None:
        params = render.RendererParams.from_dict(json.loads(args.start.read_text()), source=str(args.start))
    else:
        params = render.RendererParams()
    t0 = time.time()
    if not args.skip_geometry:
        params = fit_geometry(states[fit_rows], captures[fit_rows], params, maxiter=args.maxiter)
        fitted = ", ".join(f"{k} {getattr(params, k):.3f}" for k in GEOMETRY)
        print(f"geometry: {fitted} ({time.time() - t0:.0f} s)")
    print(f"appearance start: fit mse {pixel_error(params, states[fit_rows], images[fit_rows]):.5f}")
    params = fit_appearance(
        states[fit_rows], images[fit_rows], params, captures=captures[fit_rows], maxiter=args.maxiter
    )
    print(
        f"appearance: fit mse {pixel_error(params, states[fit_rows], images[fit_rows]):.5f} ({time.time() - t0:.0f} s)"
    )
    for name, rows in (("fit (run 1)", fit_rows), ("held out (run 2)", ~fit_rows)):
        report = evaluate(params, states[rows], images[rows])
        print(f"{name}: " + ", ".join(f"{k} {v:.4f}" for k, v in report.items()))
    args.out.write_text(json.dumps(asdict(params), indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
