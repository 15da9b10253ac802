"""Fit the renderer to the real X-Plane frames and write ``src/verigan/data/renderer_params.json``.

    nice -n 10 .venv/bin/python scripts/calibrate_renderer.py [--out src/verigan/data/renderer_params.json]

Three steps (about 20 minutes on one core):

1. Start from a **measured camera**. On the near-straight frames (|θ| < 4°) of
   ``../shared/xplane/smaller_ims``, straight lines fitted to the edge-line paint give the image slope dx/dy =
   L cos(pitch) / h of a ground line at lateral distance L from a camera at height h. The right edge's slope
   against p (≈ 2.7 at p = −7.1 m, 4.6 at −3.2 m, 9.7 at +5.8 m) gives h ≈ 1.85 m and (edge − camera offset) ≈
   12.2 m; the left edge's gives (edge + offset) ≈ 20 m, so the camera is ≈ 3.9 m right of the reference point
   and the edge lines ≈ 16 m from the centreline. The two edges meet at (202, 62) of the 430×240 frame (yaw ≈
   −2°, pitch ≈ 9°), and the vanishing point moves ≈ 6.3 px per degree of θ (focal ≈ 362 px, field of view ≈
   61°).
2. `calibrate.fit_geometry` then `calibrate.fit_appearance` (8×16 pixel error plus the lateral brightness
   profile at capture resolution) on the run-1 frames (run 2 held out). The appearance starts from what the real
   captures' lateral profile (`calibrate.lateral_profile`, near range) shows (`OBSERVED`): beyond the edge line
   the ground is at the grass level (≈ 156, no brighter shoulder); the asphalt near the edges is ≈ 155 and
   darkens smoothly towards the centreline from |u| ≈ 14 m (a broad rubber haze, ≈ 7 m wide) to ≈ 60 in the
   wheel tracks; the edge line spreads over about a metre (X-Plane's soft texture: ``paint_blur``); the tyre
   streaks are sharp-edged (``tyre_edge``, not fitted); the asphalt grain is coarser than a pixel
   (``noise_blur``) and weaker (≈ 2 gray levels pixel to pixel, against the start's white noise of 7.6).
3. **The clean stretch.** The real frames lie at downtrack 48–87 m, where tyre marks are heavy; the paper's
   data lie at 322–522 m, where there are none to fit. The published supervised MLP generator
   (``../shared/models/published/supervised_mlp.nnet``, image = (G(z, s) + 1) / 2 — the factor the fused
   ``full_mlp_supervised.nnet`` folds into its first layer) is the paper's model of the X-Plane images there:
   ``tyre_clean`` (the tyre-mark density past ``tyre_heavy_end``) is chosen on a grid to minimise the mean
   absolute difference between its mean image over z and the renders' mean over downtrack 322–522 m at a 5 × 5
   grid of (p, θ), plus the difference in per-image contrast (mean standard deviation of an image).
   ``--from-params`` reruns only this step.

Prints the TinyTaxiNet MAE on real frames vs renders (both runs) for the record.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.observations import calibrate, datasets, preprocess, render

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
MEASURED = {
    "cam_lateral": 3.9,
    "cam_height": 1.85,
    "cam_pitch": 9.1,
    "cam_yaw": -2.0,
    "hfov": 61.0,
    "runway_width": 33.0,
}
"""Step 1's measured camera (see the module docstring)."""
OBSERVED = {
    "asphalt": 155.0,
    "shoulder": 156.0,
    "grass": 156.0,
    "paint": 210.0,
    "paint_blur": 0.25,
    "tyre_heavy": 0.6,
    "tyre_broad": 0.5,
    "tyre_broad_spread": 7.0,
    "tyre_edge": 4.0,
    "noise_sd": 5.0,
    "noise_blur": 1.0,
}
"""Step 2's start for the appearance, read off the real captures' lateral profile (see the module docstring)."""
TYRE_CLEAN_GRID = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)


def generator_mean_images(generator, grid: np.ndarray, n_latent: int = 32) -> np.ndarray:
    """Mean over z ~ U[−1, 1]² of the published generator's images at (p, θ) rows of ``grid`` → (K, 8, 16)."""
    z = np.random.default_rng(0).uniform(-1, 1, (n_latent, 2))
    scale = np.array(PUBLISHED_INPUT_SCALE)
    out = []
    for p, theta in grid:
        x = np.c_[z, np.full(n_latent, p), np.full(n_latent, theta)] / scale
        out.append(((generator.evaluate(x) + 1) / 2).mean(axis=0))
    return np.asarray(out).reshape(-1, 8, 16)


def fit_tyre_clean(params, generator) -> tuple[float, dict]:
    """Step 3: the ``tyre_clean`` in `TYRE_CLEAN_GRID` whose clean-stretch renders best match G.

    Error = mean absolute difference of the mean images (G over z, renders over downtrack 322–522 m) at a
    5 × 5 grid of (p, θ), plus the absolute difference of the mean per-image standard deviation (contrast).
    """
    grid = np.array([(p, t) for p in np.linspace(-10, 10, 5) for t in np.linspace(-25, 25, 5)])
    target = generator_mean_images(generator, grid)
    target_std = generator_image_std(generator, grid)
    states = np.repeat(np.c_[grid, np.zeros(len(grid))], 8, axis=0)
    states[:, 2] = np.tile(np.linspace(322, 522, 8), len(grid))
    errors = {}
    for value in TYRE_CLEAN_GRID:
        rendered = render.render(states, seed=0, params=replace(params, tyre_clean=value))
        mean_error = np.mean(np.abs(rendered.reshape(len(grid), 8, 8, 16).mean(axis=1) - target))
        std_error = abs(rendered.reshape(len(rendered), -1).std(axis=1).mean() - target_std)
        errors[value] = float(mean_error + std_error)
    return min(errors, key=errors.get), errors


def generator_image_std(generator, grid: np.ndarray, n_latent: int = 8) -> float:
    """Mean over (p, θ) in ``grid`` and z ~ U[−1, 1]² of the standard deviation of one generated image."""
    z = np.random.default_rng(1).uniform(-1, 1, (n_latent, 2))
    scale = np.array(PUBLISHED_INPUT_SCALE)
    x = np.concatenate([np.c_[z, np.full(n_latent, p), np.full(n_latent, t)] for p, t in grid]) / scale
    return float(((generator.evaluate(x) + 1) / 2).std(axis=1).mean())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "src" / "verigan" / "data" / "renderer_params.json")
    parser.add_argument("--maxiter", type=int, default=600)
    parser.add_argument("--from-params", type=Path, default=None, help="skip steps 1-2: start step 3 here")
    args = parser.parse_args(argv)
    folder = SHARED / "xplane" / "smaller_ims"
    captures, states = datasets.read_xplane_captures(folder)
    images = preprocess.from_capture(captures)
    fit_rows = calibrate.split_by_run(folder)
    t0 = time.time()

    if args.from_params is None:
        params = replace(render.RendererParams(), **MEASURED)
        params = calibrate.fit_geometry(states[fit_rows], captures[fit_rows], params, maxiter=args.maxiter)
        print("geometry: " + ", ".join(f"{k} {getattr(params, k):.3f}" for k in calibrate.GEOMETRY))
        params = replace(params, **OBSERVED)
        params = calibrate.fit_appearance(
            states[fit_rows], images[fit_rows], params, captures=captures[fit_rows], maxiter=args.maxiter
        )
        print("appearance: " + ", ".join(f"{k} {getattr(params, k):.3f}" for k in calibrate.APPEARANCE))
    else:
        values = json.loads(args.from_params.read_text())
        params = render.RendererParams.from_dict(values, source=str(args.from_params))
    print(f"pixel mse (run 1) {calibrate.pixel_error(params, states[fit_rows], images[fit_rows]):.5f}")

    generator = load_nnet(SHARED / "models" / "published" / "supervised_mlp.nnet", normalization="ignore")
    best, errors = fit_tyre_clean(params, generator)
    print("tyre_clean vs G (mean image + contrast): " + ", ".join(f"{k:g}: {v:.4f}" for k, v in errors.items()))
    params = replace(params, tyre_clean=best)

    net = load_nnet(SHARED / "models" / "published" / "TinyTaxiNet.nnet", normalization="ignore")
    for name, rows in (("run 1 (fit)", fit_rows), ("run 2 (held out)", ~fit_rows)):
        report = calibrate.evaluate(params, states[rows], images[rows], net)
        print(f"{name}: " + ", ".join(f"{k} {v:.3f}" for k, v in report.items()))
    args.out.write_text(json.dumps(asdict(params), indent=2) + "\n")
    print(f"wrote {args.out} ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
