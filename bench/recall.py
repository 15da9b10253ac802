"""Certified recall at scale: images/s, the gap distribution, and the sampling method at equal time.

Brackets ``min_{z ∈ [−0.8, 0.8]²} ‖G(z, s) − o‖₂`` for N images (default 10,000 renders at the paper's states,
or the images of ``--data``), in ``--workers`` processes (each single-threaded BLAS: on a small shared machine
a multi-threaded BLAS spends its time waiting), then runs the paper's sampling estimate with as many latent
samples as fit in the same wall time and compares the two.

    .venv/bin/python bench/recall.py                          # 10,000 renders, the published supervised MLP
    .venv/bin/python bench/recall.py --n 500 --data data.h5   # the first 500 images of a data file
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: one BLAS thread per worker process
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "models" / "published"
PUBLISHED_SCALE = (1.0, 1.0, 6.366468343804353, 17.248858791583547)


def load_generator(spec: str):
    """The published supervised MLP (weights only, state scaling) or a shipped one, in [0, 1] images."""
    from verigan.networks import load_nnet

    if spec == "published":
        path = SHARED / "supervised_mlp.nnet"
        if not path.exists():
            raise SystemExit(f"{path} not found: ../shared/models/published is needed (or --generator embedded)")
        net = load_nnet(path, normalization="ignore", input_scale=PUBLISHED_SCALE)
    else:
        from verigan.networks.embedded import embedded_generator

        net = embedded_generator(spec.removeprefix("embedded:") if ":" in spec else "supervised")
    return net.then_affine(0.5 * np.eye(net.n_outputs), np.full(net.n_outputs, 0.5))


def _certify(args):
    spec, images, states, tol, max_splits = args
    from verigan.recall import certified_distance, latent_box

    lo, hi = latent_box(0.8)
    net = load_generator(spec)
    cpu = time.process_time()
    d = certified_distance(net, images, states, latent_lower=lo, latent_upper=hi, tol=tol, max_splits=max_splits)
    return d.lower, d.upper, d.converged, d.splits, np.array([time.process_time() - cpu])


def _sample(args):
    spec, images, states, samples = args
    from verigan.recall import latent_box, sampled_distance

    lo, hi = latent_box(0.8)
    return sampled_distance(load_generator(spec), images, states, latent_lower=lo, latent_upper=hi, samples=samples)


def _pool_map(fn, jobs, workers):
    if workers == 1:
        return [fn(j) for j in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(fn, jobs))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10_000, help="images")
    ap.add_argument("--data", type=Path, default=None, help="an .h5 data file (default: renders)")
    ap.add_argument("--generator", default="published", help="published | embedded:supervised|adversarial")
    ap.add_argument("--tol", type=float, default=1e-3)
    ap.add_argument("--max-splits", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=250, help="images per job")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    if a.data is None:
        from verigan.observations.datasets import sample_states
        from verigan.observations.render import render

        states = sample_states(a.n, a.seed)
        start = time.perf_counter()
        images = render(states, seed=a.seed).astype(np.float64)
        print(f"rendered {a.n} images at the paper's states in {time.perf_counter() - start:.1f} s")
    else:
        from verigan.observations.datasets import read_h5

        states, images = read_h5(a.data)
        states, images = states[: a.n], images[: a.n].astype(np.float64)
    n = len(images)
    flat, s2 = images.reshape(n, -1), states[:, :2]
    parts = [slice(i, i + a.chunk) for i in range(0, n, a.chunk)]

    start = time.perf_counter()
    out = _pool_map(_certify, [(a.generator, flat[p], s2[p], a.tol, a.max_splits) for p in parts], a.workers)
    seconds = time.perf_counter() - start
    lower, upper, converged, splits, cpu = (np.concatenate(x) for x in zip(*out, strict=True))
    gap = upper - lower
    print(f"certified: {n} images in {seconds:.1f} s = {n / seconds:.1f} images/s ({a.workers} workers)")
    print(f"  CPU time {cpu.sum():.1f} s = {n / cpu.sum():.1f} images per CPU-second (what an idle machine gives)")
    print(
        f"  converged (gap ≤ {a.tol:g}): {converged.mean():.1%}; splits per image "
        f"median {np.median(splits):.0f}, p90 {np.percentile(splits, 90):.0f}, max {splits.max()}"
    )
    print("  gap percentiles 50/90/99/max: " + " / ".join(f"{np.percentile(gap, q):.2e}" for q in (50, 90, 99, 100)))
    print(f"  distance (upper) median {np.median(upper):.4f}, range [{upper.min():.4f}, {upper.max():.4f}]")

    # Sampling at equal time: time 1024 grid points per image on the first jobs (same workers), then spend
    # the certified run's wall time on it.
    probe = parts[: max(1, a.workers)]
    t0 = time.perf_counter()
    _pool_map(_sample, [(a.generator, flat[p], s2[p], 1024) for p in probe], a.workers)
    per_sample = (time.perf_counter() - t0) / (1024 * sum(len(flat[p]) for p in probe))
    samples = max(1, int(seconds / (per_sample * n)))
    start = time.perf_counter()
    res = _pool_map(_sample, [(a.generator, flat[p], s2[p], samples) for p in parts], a.workers)
    s_seconds = time.perf_counter() - start
    sampled = np.concatenate([r.distance for r in res])
    k = res[0].samples
    print(f"sampling at equal time: {k} grid points per image in {s_seconds:.1f} s")
    over = sampled - upper
    print(
        f"  sampled − certified upper: median {np.median(over):.2e}, p90 {np.percentile(over, 90):.2e}, "
        f"max {over.max():.2e}; sampled above certified upper + tol for {(over > a.tol).mean():.1%} of images"
    )
    print(f"  sampled − certified lower: min {(sampled - lower).min():.2e} (≥ 0: no sample beats a certified bound)")
    print(f"  ratio of time: certified / sampling = {seconds / s_seconds:.2f} (the machine is shared: noisy)")


if __name__ == "__main__":
    main()
