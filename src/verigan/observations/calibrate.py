"""Fit the renderer's free camera and scene parameters to real X-Plane frames.

Objective: the mean squared difference between the real 8×16 TinyTaxiNet inputs and the renders at the same
labelled states (p, θ, downtrack), with the per-image nuisance switched off (gain, offset and tyre-strength
spread 0; the image-noise texture kept at its level, since it shifts the brightest-16 block means) and one fixed
seed, so that the objective is a deterministic function of the parameters. Optimiser: scipy's Nelder–Mead
(adaptive) on the parameters in `FREE`, each scaled by a typical step, in two rounds.

Held-out check: the frames are split by trajectory — ``..._clear_1_*`` fits, ``..._clear_2_*`` is only reported —
so the fit is not judged on the images it saw.

Run as ``python -m verigan.observations.calibrate ../shared/xplane/smaller_ims --out src/verigan/data/renderer_params.json``
(a few minutes on 2 cores; use ``nice``). This module is a script at the edge: it reads files and prints.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from verigan.observations import datasets, render

FREE: dict[str, float] = {
    "cam_lateral": 0.5,
    "cam_height": 0.3,
    "cam_pitch": 1.0,
    "cam_yaw": 1.0,
    "hfov": 3.0,
    "runway_width": 2.0,
    "center_width": 0.3,
    "dash_phase": 5.0,
    "paint": 15.0,
    "shoulder": 10.0,
    "grass": 10.0,
    "haze": 15.0,
    "tyre_heavy": 0.1,
    "tyre_spread": 1.0,
    "tyre_offset": 1.0,
    "noise_sd": 2.0,
}
"""The fitted parameters and their typical steps (the optimiser's scaling)."""
LIMITS: dict[str, tuple[float, float]] = {
    "cam_height": (0.3, 10.0),
    "hfov": (20.0, 120.0),
    "center_width": (0.05, 3.0),
    "noise_sd": (0.0, 40.0),
    "tyre_heavy": (0.0, 1.0),
    "tyre_spread": (0.2, 15.0),
    "runway_width": (10.0, 80.0),
}
"""Box the optimiser's values are clipped to (physical sense; Nelder–Mead is unconstrained)."""
FIT_SEED = 0


def objective_params(params: render.RendererParams) -> render.RendererParams:
    """The parameters the objective renders with: nuisance spread off, except the noise texture."""
    return replace(params, gain_sd=0.0, offset_sd=0.0, tyre_sd=0.0)


def pixel_error(params: render.RendererParams, states: np.ndarray, images: np.ndarray) -> float:
    """Mean squared 8×16 difference between renders at ``states`` and the real ``images`` (N, 8, 16)."""
    rendered = render.render(states, seed=FIT_SEED, params=objective_params(params))
    return float(np.mean((rendered.astype(np.float64) - images) ** 2))


def fit(
    states: np.ndarray, images: np.ndarray, start: render.RendererParams, *, maxiter: int = 400, log=print
) -> render.RendererParams:
    """Minimise `pixel_error` over `FREE` from ``start`` with Nelder–Mead; returns the fitted parameters."""
    from scipy.optimize import minimize

    names = list(FREE)
    scale = np.array([FREE[k] for k in names])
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
        err = pixel_error(unpack(x), states, images)
        if evaluations[0] % 50 == 0:
            log(f"  evaluation {evaluations[0]}: mse {err:.5f}")
        return err

    result = minimize(f, x0, method="Nelder-Mead", options={"maxiter": maxiter, "adaptive": True, "xatol": 1e-3})
    return unpack(result.x)


def evaluate(params, states, images, network=None) -> dict:
    """Pixel error (mean absolute, 8×16) and, given TinyTaxiNet, its MAE on real and rendered images."""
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
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--maxiter", type=int, default=400)
    parser.add_argument("--network", type=Path, default=None, help="TinyTaxiNet.nnet, to report its MAE")
    args = parser.parse_args(argv)

    images, states = datasets.read_xplane_folder(args.folder)
    fit_rows = split_by_run(args.folder)
    if args.start is not None:
        params = render.RendererParams.from_dict(json.loads(args.start.read_text()), source=str(args.start))
    else:
        params = render.RendererParams()
    network = None
    if args.network is not None:
        from verigan.networks import load_nnet  # only for the report

        network = load_nnet(args.network, normalization="ignore")
    t0 = time.time()
    print(f"start: fit mse {pixel_error(params, states[fit_rows], images[fit_rows]):.5f}")
    for k in range(args.rounds):
        params = fit(states[fit_rows], images[fit_rows], params, maxiter=args.maxiter)
        print(f"round {k + 1}: fit mse {pixel_error(params, states[fit_rows], images[fit_rows]):.5f} "
              f"({time.time() - t0:.0f} s)")
    for name, rows in (("fit (run 1)", fit_rows), ("held out (run 2)", ~fit_rows)):
        report = evaluate(params, states[rows], images[rows], network)
        print(f"{name}: " + ", ".join(f"{k} {v:.4f}" for k, v in report.items()))
    args.out.write_text(json.dumps(asdict(params), indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
