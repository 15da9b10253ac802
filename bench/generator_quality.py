"""Generator and controller quality on held-out renders (not a test: prints figures, writes plots).

For each held-out image o with state s: the sampling-based nearest-generated-image distance min_z
‖(G(z, s) + 1)/2 − o‖₂ over a grid of z in the latent box [−0.8, 0.8]² (images in the controller's
[0, 1]), for the supervised and the adversarial MLP generator; their recall curves (fraction of
images within r), recall at r_max = 1.0; a sample grid (rows: held-out states, first column the
render, then G at fixed z) where mode collapse shows as identical columns; and the shipped
controller's MAE beside the published TinyTaxiNet's (normalisation ignored) on the same renders.

    .venv/bin/python bench/generator_quality.py --heldout /work/runs/heldout.h5 --out /work/runs/quality

Sampling gives an upper bound on the true nearest distance (so recall here is a lower bound of the sampled
generator's recall); the certified version is ``verigan recall``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from verigan.learning import read_training_data, write_grid_png
from verigan.networks import load_nnet
from verigan.networks.embedded import embedded_controller, embedded_generator

PUBLISHED = Path(__file__).resolve().parents[2] / "shared" / "models" / "published" / "TinyTaxiNet.nnet"


def nearest_distances(generator, states, images, z_grid, *, chunk=64):
    """min over z in ``z_grid`` (K, 2) of ‖(G(z, s_i) + 1)/2 − o_i‖₂ for each image; shape (N,)."""
    n, k = len(states), len(z_grid)
    out = np.empty(n)
    flat = images.reshape(n, 128).astype(np.float32)
    for i in range(0, n, chunk):
        s = states[i : i + chunk, :2]
        m = len(s)
        x = np.concatenate([np.tile(z_grid, (m, 1)), np.repeat(s, k, axis=0)], axis=1)
        g = (generator.evaluate(x, dtype=np.float32).reshape(m, k, 128) + 1) / 2
        out[i : i + m] = np.sqrt(np.min(np.sum((g - flat[i : i + m, None, :]) ** 2, axis=2), axis=1))
    return out


def recall_curve(distances, radii):
    return np.array([(distances <= r).mean() for r in radii])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--heldout", required=True, type=Path, help="held-out renders (HDF5, VerifyGAN layout)")
    parser.add_argument("--supervised", type=Path, help="supervised MLP NNet (default: the shipped one)")
    parser.add_argument("--adversarial", type=Path, help="adversarial MLP NNet (default: the shipped one)")
    parser.add_argument("--controller", type=Path, help="controller NNet (default: the shipped one)")
    parser.add_argument("--published", type=Path, default=PUBLISHED, help="published TinyTaxiNet.nnet")
    parser.add_argument("--n-images", type=int, default=500, help="held-out images for the distances")
    parser.add_argument("--z-grid", type=int, default=32, help="z grid points per latent axis in [-0.8, 0.8]")
    parser.add_argument("--r-max", type=float, default=1.0)
    parser.add_argument("--out", type=Path, help="folder for recall.png, samples.png, quality.json")
    args = parser.parse_args(argv)

    data = read_training_data(args.heldout)
    generators = {
        "supervised": load_nnet(args.supervised) if args.supervised else embedded_generator("supervised"),
        "adversarial": load_nnet(args.adversarial) if args.adversarial else embedded_generator("adversarial"),
    }
    axis = np.linspace(-0.8, 0.8, args.z_grid)
    z_grid = np.stack(np.meshgrid(axis, axis), axis=-1).reshape(-1, 2)
    n = min(args.n_images, len(data))
    states, images = data.states[:n], data.images[:n]
    radii = np.linspace(0.0, 3.0, 61)
    results: dict = {
        "heldout": str(args.heldout),
        "n_images": n,
        "z_samples": len(z_grid),
        "r_max": args.r_max,
    }
    curves = {}
    print(f"held-out renders: {args.heldout} ({len(data)} images; {n} used), z grid {args.z_grid}x{args.z_grid}")
    for name, g in generators.items():
        t = time.perf_counter()
        d = nearest_distances(g, states, images, z_grid)
        curves[name] = recall_curve(d, radii)
        recall = float((d <= args.r_max).mean())
        results[name] = {
            "recall_at_r_max": recall,
            "median_distance": float(np.median(d)),
            "mean_distance": float(d.mean()),
            "p90_distance": float(np.quantile(d, 0.9)),
            "seconds": time.perf_counter() - t,
        }
        print(
            f"{name:12s} recall@{args.r_max:g} {recall:.3f}  nearest distance median {np.median(d):.3f} "
            f"mean {d.mean():.3f} p90 {np.quantile(d, 0.9):.3f}  ({time.perf_counter() - t:.1f} s)"
        )

    controllers = {"shipped": load_nnet(args.controller) if args.controller else embedded_controller()}
    if args.published.exists():
        controllers["published"] = load_nnet(args.published, normalization="ignore")
    else:
        print(f"note: {args.published} not found; published TinyTaxiNet skipped")
    x = data.images.reshape(len(data), 128).astype(np.float64)
    for name, c in controllers.items():
        err = np.abs(c.evaluate(x) - data.states[:, :2])
        results[f"controller_{name}"] = {
            "mae_p_m": float(err[:, 0].mean()),
            "mae_theta_deg": float(err[:, 1].mean()),
        }
        print(
            f"controller {name:10s} MAE p {err[:, 0].mean():.3f} m  theta {err[:, 1].mean():.3f} deg (all {len(data)})"
        )

    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "quality.json").write_text(json.dumps(results, indent=2) + "\n")
        _plots(args.out, radii, curves, args.r_max, generators, states, images)
        print(f"wrote {args.out}/quality.json, recall.png, samples_*.png")


def _plots(out, radii, curves, r_max, generators, states, images):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, curve in curves.items():
        ax.plot(radii, curve, label=f"{name} MLP")
    ax.axvline(r_max, color="grey", linestyle=":")
    ax.set(xlabel="r (L2, images in [0, 1])", ylabel="recall", ylim=(0, 1.02))
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "recall.png", dpi=120)
    plt.close(fig)
    rows, cols = 8, 8
    z = np.random.default_rng(0).uniform(-0.8, 0.8, (cols - 1, 2))
    for name, g in generators.items():
        tiles = []
        for i in range(rows):
            x = np.concatenate([z, np.repeat(states[i : i + 1, :2], cols - 1, axis=0)], axis=1)
            tiles.append(images[i])
            tiles.extend((g.evaluate(x).reshape(-1, 8, 16) + 1) / 2)
        write_grid_png(np.array(tiles), out / f"samples_{name}.png", cols=cols)


if __name__ == "__main__":
    main()
