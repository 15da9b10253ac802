"""Are the shipped networks in step with the renderer? (issue 20's targets; not a test: prints figures).

On fresh renders (`verigan dataset --n 500 --seed 123`, the default downtrack range), for the shipped networks
(or the NNet files given):

* the controller's MAE in p and θ beside the published TinyTaxiNet's (read with its weights only);
* the supervised (with ``--with-adversarial`` also the adversarial) generator's certified recall at r_max = 1:
  the share of renders whose certified upper bound of min_z ‖G(z, s) − o‖₂ over z ∈ [−0.8, 0.8]² is at most
  r_max (images in [0, 1]);
* the closed loop of the report (`verigan run`'s starts, duration and seeds) on rendered and on generated
  images: the distance between the two runs' final crosstrack errors from every start, for several seeds.

    .venv/bin/python bench/shipped_networks.py [--renders renders.h5] [--controller C.nnet] [--supervised G.nnet]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from verigan.networks import load_nnet
from verigan.networks.embedded import embedded_controller, embedded_generator
from verigan.observations.datasets import read_h5
from verigan.pipeline.simulate_stage import SIM_DURATION, SIM_STARTS_P
from verigan.recall import certified_distance, latent_box
from verigan.simulate.trajectories import PAPER_COEFFS, generated_observer, rendered_observer, simulate

PUBLISHED = Path(__file__).resolve().parents[2] / "shared" / "models" / "published" / "TinyTaxiNet.nnet"
LATENT_BOUND = 0.8


def _renders(path: Path | None, n: int, seed: int, tmp: Path) -> Path:
    if path is not None:
        return path
    out = tmp / f"renders_{n}_{seed}.h5"
    cmd = [sys.executable, "-m", "verigan.cli.main", "dataset", "--n", str(n), "--seed", str(seed), "--out", str(out)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def _image_net(generator):
    """The generator with its [−1, 1] images mapped to the controller's [0, 1]."""
    return generator.then_affine(0.5 * np.eye(generator.n_outputs), np.full(generator.n_outputs, 0.5))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--renders", type=Path, help="HDF5 renders (default: render --n/--seed afresh)")
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--controller", type=Path, help="controller NNet (default: the shipped one)")
    parser.add_argument("--supervised", type=Path, help="supervised MLP NNet (default: the shipped one)")
    parser.add_argument("--adversarial", type=Path, help="adversarial MLP NNet (default: the shipped one)")
    parser.add_argument("--published", type=Path, default=PUBLISHED)
    parser.add_argument("--r-max", type=float, default=1.0)
    parser.add_argument("--recall-max-splits", type=int, default=500)
    parser.add_argument("--sim-seeds", type=int, default=5, help="closed-loop seeds 0..K-1 (the report uses 0)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--with-adversarial", action="store_true", help="also the adversarial generator's recall")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        states, images = read_h5(_renders(args.renders, args.n, args.seed, Path(tmp)))
    print(f"renders: {len(states)} (seed {args.seed})")
    x = images.reshape(len(images), -1).astype(np.float64)

    controllers = {"shipped": load_nnet(args.controller) if args.controller else embedded_controller()}
    if args.published.exists():
        controllers["published TinyTaxiNet"] = load_nnet(args.published, normalization="ignore")
    for name, net in controllers.items():
        err = np.abs(net.evaluate(x) - states[:, :2])
        print(f"controller {name:22s} MAE p {err[:, 0].mean():.3f} m   θ {err[:, 1].mean():.3f} deg")

    generators = {"supervised": load_nnet(args.supervised) if args.supervised else embedded_generator("supervised")}
    if args.with_adversarial:
        generators["adversarial"] = (
            load_nnet(args.adversarial) if args.adversarial else embedded_generator("adversarial")
        )
    lo, hi = latent_box(LATENT_BOUND)
    for name, g in generators.items():
        start = time.perf_counter()
        d = certified_distance(
            _image_net(g),
            x,
            states[:, :2],
            latent_lower=lo,
            latent_upper=hi,
            max_splits=args.recall_max_splits,
            workers=args.workers,
        )
        print(
            f"generator {name:11s} certified recall@{args.r_max:g} {np.mean(d.upper <= args.r_max):.3f} "
            f"(lower-bound recall {np.mean(d.lower <= args.r_max):.3f}), distance median {np.median(d.upper):.3f}, "
            f"converged {d.converged.mean():.3f}  ({time.perf_counter() - start:.0f} s)"
        )

    controller = controllers["shipped"]
    starts = np.array(SIM_STARTS_P)
    gaps = []
    for seed in range(args.sim_seeds):
        ends = {}
        for kind, observe in (
            ("rendered", rendered_observer(seed)),
            (
                "generated",
                generated_observer(_image_net(generators["supervised"]), latent_bound=LATENT_BOUND, seed=seed),
            ),
        ):
            ends[kind] = simulate(controller, observe, starts, 0.0, duration=SIM_DURATION, coeffs=PAPER_COEFFS).p[:, -1]
        gap = np.abs(ends["rendered"] - ends["generated"])
        gaps.append(gap)
        print(
            f"closed loop seed {seed}: final p rendered {np.array2string(ends['rendered'], precision=2)} "
            f"generated {np.array2string(ends['generated'], precision=2)}  |difference| max {gap.max():.2f} m"
        )
    gaps = np.array(gaps)
    print(
        f"closed loop, starts p0 = {starts.tolist()} m, {SIM_DURATION:g} s: |final p rendered − generated| "
        f"max {gaps.max():.2f} m (seed 0, the report's: {gaps[0].max():.2f} m), mean {gaps.mean():.2f} m"
    )


if __name__ == "__main__":
    main()
