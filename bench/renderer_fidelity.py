"""Renderer fidelity: the published TinyTaxiNet on real X-Plane frames vs renders at the same labelled states.

Prints, for the calibration run (``..._clear_1_*``) and the held-out run (``..._clear_2_*``) of
``../shared/xplane/smaller_ims``: TinyTaxiNet's MAE of p̂ (m) and θ̂ (deg) on the real frames and on renders
at their labelled states, and the mean absolute 8×16 pixel difference real vs rendered; then TinyTaxiNet's MAE
on renders over the paper's state range (p ∈ [−11, 11] m, θ ∈ [−30, 30]°, downtrack ∈ [322, 522] m) per |θ|
band; then the render throughput. Writes a contact sheet PNG (real capture | render | real 8×16 | rendered
8×16).

    .venv/bin/python bench/renderer_fidelity.py [--n-range 2000] [--n-speed 1000] [--seeds 5] [--sheet F.png]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.observations import calibrate, datasets, render
from verigan.observations import preprocess as pp

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def mae(net, images, states):
    y = net.evaluate(images.reshape(len(images), -1).astype(np.float64))
    return np.mean(np.abs(y[:, 0] - states[:, 0])), np.mean(np.abs(y[:, 1] - states[:, 1]))


def contact_sheet(folder: Path, names, states, images, rendered, params, rows, path: Path):
    """One row per frame: real capture | rendered capture | real 8×16 | rendered 8×16 (upscaled ×16,
    nearest)."""
    lines = []
    captures = render.render_capture(states[rows], seed=0, params=params)
    for k, i in enumerate(rows):
        with Image.open(folder / names[i]) as im:
            real_capture = pp.capture_from_screenshot(np.asarray(im.convert("RGB")))
        small = [np.kron(x[i], np.ones((16, 16))) for x in (images, rendered)]
        small = [np.clip(np.rint(s * 255), 0, 255).astype(np.uint8) for s in small]
        pad = np.zeros((200 - 128, 256), dtype=np.uint8)
        line = [real_capture, captures[k]] + [np.vstack([s, pad]) for s in small]
        lines.append(np.hstack([np.pad(x, ((2, 2), (2, 2)), constant_values=255) for x in line]))
    Image.fromarray(np.vstack(lines)).save(path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-range", type=int, default=2000, help="renders over the paper's state range")
    parser.add_argument("--n-speed", type=int, default=1000, help="renders timed for the throughput")
    parser.add_argument("--seeds", type=int, default=5, help="nuisance seeds for the renders at labelled states")
    parser.add_argument("--sheet", type=Path, default=Path("renderer_fidelity.png"), help="contact sheet PNG")
    args = parser.parse_args(argv)
    folder = SHARED / "xplane" / "smaller_ims"
    net_path = SHARED / "models" / "published" / "TinyTaxiNet.nnet"
    if not (folder / "labels.csv").exists() or not net_path.exists():
        print(f"skipped: {folder} or {net_path} not found (../shared is needed)")
        return 0
    net = load_nnet(net_path, normalization="ignore")
    params = render.default_params()
    images, states = datasets.read_xplane_folder(folder)
    import csv

    with open(folder / "labels.csv") as f:
        names = [row["image_filename"] for row in csv.DictReader(f)]
    fit_rows = calibrate.split_by_run(folder)
    seeds = range(args.seeds)
    renders = [render.render(states, seed=seed, params=params) for seed in seeds]
    rendered = renders[0]

    print("TinyTaxiNet (published, X-Plane-trained) on real frames vs renders at the same labelled states")
    print(f"(renders: mean over {args.seeds} nuisance seeds, ± their standard deviation)")
    print(
        f"{'frames':<22}{'n':>4}  {'real p':>7} {'real θ':>7}  {'render p':>13} {'render θ':>13}  "
        f"{'ratio p':>7} {'ratio θ':>7}  {'|pixel diff|':>12}"
    )
    all_rows = np.ones_like(fit_rows)
    for name, rows in (("calibration (run 1)", fit_rows), ("held out (run 2)", ~fit_rows), ("all", all_rows)):
        rp, rt = mae(net, images[rows], states[rows])
        per_seed = np.array([mae(net, r[rows], states[rows]) for r in renders])
        gp, gt = per_seed.mean(axis=0)
        sp, st = per_seed.std(axis=0)
        pix = np.mean([np.mean(np.abs(r[rows] - images[rows])) for r in renders])
        print(
            f"{name:<22}{rows.sum():>4}  {rp:7.3f} {rt:7.3f}  {gp:7.3f} ±{sp:5.3f} {gt:7.3f} ±{st:5.3f}  "
            f"{gp / rp:7.2f} {gt / rt:7.2f}  {pix:12.4f}"
        )
    zp, zt = np.mean(np.abs(states[:, 0])), np.mean(np.abs(states[:, 1]))
    print(f"(always 0: p {zp:.3f} m, θ {zt:.3f}°; MAE in m and degrees)")

    sample = datasets.sample_states(args.n_range, 1)
    obs = render.render(sample, seed=1, params=params)
    y = net.evaluate(obs.reshape(len(obs), -1).astype(np.float64))
    print(f"\nTinyTaxiNet on {args.n_range} renders over the paper's range (downtrack 322–522 m), per |θ| band")
    print(f"{'|θ| band':<12}{'n':>6}  {'MAE p (m)':>10} {'MAE θ (°)':>10}  {'corr p':>7} {'corr θ':>7}")
    for lo, hi in ((0, 10), (10, 20), (20, 30)):
        rows = (np.abs(sample[:, 1]) >= lo) & (np.abs(sample[:, 1]) <= hi)
        ep = np.mean(np.abs(y[rows, 0] - sample[rows, 0]))
        et = np.mean(np.abs(y[rows, 1] - sample[rows, 1]))
        cp = np.corrcoef(y[rows, 0], sample[rows, 0])[0, 1]
        ct = np.corrcoef(y[rows, 1], sample[rows, 1])[0, 1]
        print(f"{f'{lo}–{hi}°':<12}{rows.sum():>6}  {ep:10.3f} {et:10.3f}  {cp:7.3f} {ct:7.3f}")
    print(f"(always 0: p {np.mean(np.abs(sample[:, 0])):.3f} m, θ {np.mean(np.abs(sample[:, 1])):.3f}°)")
    generator_path = SHARED / "models" / "published" / "supervised_mlp.nnet"
    if generator_path.exists():  # for reference: the paper's own model of the images at these states
        generator = load_nnet(generator_path, normalization="ignore")
        z = np.random.default_rng(3).uniform(-0.8, 0.8, (len(sample), 2))
        x = np.c_[z, sample[:, :2]] / np.array(PUBLISHED_INPUT_SCALE)
        g = (generator.evaluate(x) + 1) / 2  # the factor full_mlp_supervised.nnet folds into its first layer
        yg = net.evaluate(g)
        print("reference: TinyTaxiNet on the published supervised MLP generator, same states, z ~ U[-0.8, 0.8]²")
        for lo, hi in ((0, 10), (10, 20), (20, 30)):
            rows = (np.abs(sample[:, 1]) >= lo) & (np.abs(sample[:, 1]) <= hi)
            ep = np.mean(np.abs(yg[rows, 0] - sample[rows, 0]))
            et = np.mean(np.abs(yg[rows, 1] - sample[rows, 1]))
            print(f"{f'{lo}–{hi}°':<12}{rows.sum():>6}  {ep:10.3f} {et:10.3f}")

    speed_states = datasets.sample_states(args.n_speed, 2)
    t0 = time.perf_counter()
    render.render(speed_states, seed=2, params=params)
    dt = time.perf_counter() - t0
    print(
        f"\nthroughput: {args.n_speed} renders (8×16, 2×2 supersampling far rows) in {dt:.2f} s = "
        f"{args.n_speed / dt:.0f} images/s ({10000 * dt / args.n_speed:.0f} s per 10,000)"
    )

    sheet_rows = list(np.nonzero(fit_rows)[0][::12]) + list(np.nonzero(~fit_rows)[0][::12])
    contact_sheet(folder, names, states, images, rendered, params, sheet_rows, args.sheet)
    print(f"contact sheet: {args.sheet} (real capture | render | real 8×16 | rendered 8×16)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
