"""``verigan recall``: certified distances from real (or rendered) images to a generator's images, and recall.

For each image o with state s it brackets ``min_{z ∈ [−b, b]²} ‖G(z, s) − o‖₂`` (``verigan.recall``), beside
the paper's sampling estimate, and writes ``--out`` (.npz) with the figures beside it: ``<stem>_hist.png``
(distance histograms, both generators with ``--compare``), ``<stem>_recall.png`` (recall curves from the upper
and lower bounds) and ``<stem>_pairs.png`` (closest and furthest images with their nearest generated images).
Distances use the [0, 1] image convention: the generator's output g becomes ``image-scale · g + image-shift``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import load_network, make_search, network_conventions, workers_option, write_npz

EMBEDDED = "embedded:"


def load_generator(spec: str, nnet_normalization, input_scale, image_scale, image_shift, option="--generator"):
    """A generator from a file or ``embedded:supervised|adversarial``, mapped to the [0, 1] images."""
    if not (np.isfinite(image_scale) and np.isfinite(image_shift)):
        raise InputError(f"--image-scale {image_scale:g} --image-shift {image_shift:g}: must be finite")
    if spec.startswith(EMBEDDED):
        from verigan.networks.embedded import GENERATOR_KINDS, embedded_generator

        if spec[len(EMBEDDED) :] not in GENERATOR_KINDS:
            shipped = ", ".join(EMBEDDED + k for k in GENERATOR_KINDS)
            raise InputError(f"{option} {spec}: no such embedded generator (shipped: {shipped})")
        net = embedded_generator(spec[len(EMBEDDED) :])
    else:
        net = load_network(Path(spec), nnet_normalization, input_scale)
    return net.then_affine(image_scale * np.eye(net.n_outputs), np.full(net.n_outputs, image_shift))


def read_data(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Images (N, 8, 16) in [0, 1] and states (N, 3) from an HDF5 data file or an X-Plane PNG folder."""
    from verigan.observations.datasets import read_h5, read_xplane_folder

    if path.is_dir():
        images, states = read_xplane_folder(path)
    elif path.suffix.lower() in (".h5", ".hdf5"):
        states, images = read_h5(path)
    elif not path.exists():
        raise InputError(f"--data {path}: no such file or folder")
    else:
        raise InputError(f"--data {path}: expected an .h5 file or an X-Plane folder with labels.csv")
    if len(images) == 0:
        raise InputError(f"--data {path}: no images")
    lo, hi = float(np.min(images)), float(np.max(images))
    if lo < -1e-6 or hi > 1 + 1e-6:
        raise InputError(f"--data {path}: image values span [{lo:g}, {hi:g}], expected images in [0, 1]")
    return np.asarray(images, dtype=np.float64), np.asarray(states, dtype=np.float64)


@click.command()
@click.option(
    "--generator",
    "generator",
    default="embedded:supervised",
    show_default=True,
    help="Generator (z1, z2, p, θ) -> 128 pixels: a .nnet/.onnx/.pt file or embedded:supervised|adversarial.",
)
@click.option("--compare", "compare", default=None, help="A second generator, drawn beside the first.")
@click.option(
    "--data",
    "data",
    required=True,
    type=click.Path(path_type=Path),
    help="Images with states: data.h5 (X_train states, y_train images) or an X-Plane PNG folder.",
)
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Results (.npz).")
@click.option("--latent-bound", type=click.FloatRange(min=0.0, min_open=True), default=0.8, show_default=True)
@click.option("--max-images", type=click.IntRange(min=1), default=None, help="Use the first N images only.")
@click.option(
    "--tol",
    type=click.FloatRange(min=0.0, min_open=True),
    default=1e-3,
    show_default=True,
    help="Target gap upper − lower per image.",
)
@click.option(
    "--max-splits",
    type=click.IntRange(min=0),
    default=500,
    show_default=True,
    help="Sub-box splits per image before giving up (reported unconverged).",
)
@click.option(
    "--state-radius",
    type=click.FloatRange(min=0.0),
    default=0.0,
    show_default=True,
    help="Half-width of the state box around each image's state (the paper: 1e-5).",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1),
    default=1024,
    show_default=True,
    help="Latent grid points per image for the sampling distance.",
)
@click.option("--image-scale", type=float, default=0.5, show_default=True, help="Image = scale · G + shift.")
@click.option("--image-shift", type=float, default=0.5, show_default=True)
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write the PNG figures.")
@workers_option("Processes for the certified distances (the results do not depend on it).")
@click.option(
    "--chunk", type=click.IntRange(min=1), default=250, show_default=True, help="Images per independent search."
)
@network_conventions
def cli(
    generator,
    compare,
    data,
    out,
    latent_bound,
    max_images,
    tol,
    max_splits,
    state_radius,
    samples,
    image_scale,
    image_shift,
    figures,
    workers,
    chunk,
    nnet_normalization,
    input_scale,
):
    """Certified nearest-generated-image distances and recall curves."""
    from verigan.recall import RECALL_SEARCH, certified_distance, latent_box, sampled_distance

    if out.suffix != ".npz":
        raise InputError(f"--out {out}: expected a .npz path")
    if out.is_dir():
        raise InputError(f"--out {out}: cannot write (Is a directory)")
    search = make_search(RECALL_SEARCH, {"tol": tol, "max_splits": max_splits})
    images, states = read_data(data)
    if max_images is not None:
        images, states = images[:max_images], states[:max_images]
    lo, hi = latent_box(latent_bound)
    specs = {"generator": generator} if compare is None else {"generator": generator, "compare": compare}
    results, sampled, nets, timings = {}, {}, {}, {}
    for key, spec in specs.items():
        net = load_generator(spec, nnet_normalization, input_scale, image_scale, image_shift, f"--{key}")
        if net.n_inputs != 4 or net.n_outputs != images[0].size:
            raise InputError(
                f"--{key} {spec}: takes {net.n_inputs} inputs and gives {net.n_outputs} outputs; a generator "
                f"takes (z1, z2, p, θ) and gives the {images[0].size} pixels of the images in {data}"
            )
        _check_states_in_domain(net, states[:, :2], state_radius, f"--{key} {spec}", data)
        nets[key] = net
    for key, net in nets.items():
        start = time.perf_counter()
        with click.progressbar(length=len(images), label=f"{key}: certified distances", file=sys.stderr) as bar:
            done = [0]

            def progress(settled, total, bar=bar, done=done):
                bar.update(settled - done[0])
                done[0] = settled

            results[key] = certified_distance(
                net,
                images,
                states[:, :2],
                search,
                latent_lower=lo,
                latent_upper=hi,
                state_radius=state_radius,
                progress=progress,
                chunk=chunk,
                workers=workers,
            )
        timings[key] = time.perf_counter() - start
        sampled[key] = sampled_distance(net, images, states[:, :2], latent_lower=lo, latent_upper=hi, samples=samples)

    arrays = dict(
        states=states,
        latent_bound=latent_bound,
        tol=tol,
        max_splits=max_splits,
        chunk=chunk,
        state_radius=state_radius,
        samples=sampled["generator"].samples,
        image_scale=image_scale,
        image_shift=image_shift,
        data=str(data),
    )
    for key, r in results.items():
        prefix = "" if key == "generator" else "compare_"
        arrays.update(
            {
                f"{prefix}generator_name": specs[key],
                f"{prefix}lower": r.lower,
                f"{prefix}upper": r.upper,
                f"{prefix}z_best": r.z_best,
                f"{prefix}converged": r.converged,
                f"{prefix}splits": r.splits,
                f"{prefix}sampled": sampled[key].distance,
                f"{prefix}sampled_z": sampled[key].z_best,
                f"{prefix}seconds": timings[key],
            }
        )
    write_npz(out, arrays)
    for key, r in results.items():
        gap = r.upper - r.lower
        click.echo(
            f"{specs[key]}: {len(images)} images in {timings[key]:.1f} s, "
            f"converged {int(r.converged.sum())}, median distance {np.median(r.upper):.4f}, "
            f"max gap {gap.max():.2e}, sampling ({sampled[key].samples} pts) − certified upper: "
            f"median {np.median(sampled[key].distance - r.upper):.2e}"
        )
    click.echo(f"wrote {out}")
    if figures:
        for path in _figures(out, images, states, results, nets, specs):
            click.echo(f"wrote {path}")


def _check_states_in_domain(net, states, radius: float, what: str, data: Path) -> None:
    """Refuse images whose state box lies outside the generator's input domain (it could not generate them)."""
    if net.domain is None:
        return
    lo, hi = net.domain[0][2:], net.domain[1][2:]
    outside = ((states + radius) < lo) | ((states - radius) > hi)
    if outside.any():
        i, d = (int(k) for k in np.argwhere(outside)[0])
        raise InputError(
            f"--data {data}: image {i} has {('p', 'θ')[d]} = {states[i, d]:g}, outside the domain "
            f"[{lo[d]:g}, {hi[d]:g}] of {what} ({int(outside.any(axis=1).sum())} such images)"
        )


def _figures(out: Path, images, states, results, nets, specs) -> list[Path]:
    from verigan.recall import extremes, radii, recall_curve
    from verigan.report import recall_figures as rf

    names = {key: _label(spec) for key, spec in specs.items()}
    named = {names[k]: r for k, r in results.items()}
    r = radii(*[x.upper for x in results.values()])
    curves = {names[k]: (recall_curve(x.upper, r), recall_curve(x.lower, r)) for k, x in results.items()}
    written = []
    figs = {"hist": rf.distance_histograms(named), "recall": rf.recall_curves(r, curves)}
    for key, res in results.items():
        closest, furthest = extremes(res.upper, k=4)
        pick = np.r_[closest, furthest]
        generated = nets[key].evaluate(np.c_[res.z_best[pick], states[pick, :2]]).reshape(-1, *images.shape[1:])
        labels = [f"closest {i + 1}" for i in range(len(closest))] + [f"furthest {i + 1}" for i in range(len(furthest))]
        suffix = "pairs" if key == "generator" else "pairs_compare"
        figs[suffix] = rf.image_pairs(
            images[pick], generated, res.upper[pick], labels, title=f"{names[key]}: closest and furthest"
        )
    for suffix, fig in figs.items():
        path = out.with_name(f"{out.stem}_{suffix}.png")
        fig.savefig(path, dpi=120)
        written.append(path)
    return written


def _label(spec: str) -> str:
    return spec[len(EMBEDDED) :] if spec.startswith(EMBEDDED) else Path(spec).stem
