"""``verigan simulate``: closed-loop trajectories with the controller seeing rendered vs generated images.

From ``--starts`` crosstrack errors evenly spaced over ``--p-range`` (the paper's nine, −8 to 8 m), the
aircraft taxis for ``--duration`` seconds, the controller observing every second either the runway renderer's
image or the generator's image with a fresh latent z ~ U[−b, b]². Writes ``--out`` (.npz: per run
``rendered_*`` and ``generated_*`` arrays) with ``<stem>_trajectories.png`` (crosstrack against downtrack,
runway edges ±10 m) and ``<stem>_predictions.png`` (predicted against true p and θ, the line y = x) beside it.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from verigan._errors import InputError
from verigan.cli._options import load_network, network_conventions, require_finite, write_npz
from verigan.cli.recall import load_generator

FIELDS = ("p", "theta", "downtrack", "p_true", "theta_true", "p_hat", "theta_hat", "phi")


def load_controller(spec: str, normalization: str):
    """The controller from a file, or the shipped one for ``embedded`` (or ``embedded:controller``)."""
    if spec in ("embedded", "embedded:controller"):
        from verigan.networks.embedded import embedded_controller

        return embedded_controller()
    return load_network(Path(spec), normalization)


@click.command()
@click.option(
    "--controller",
    "controller",
    default="embedded",
    show_default=True,
    help="Image controller 128 -> (p̂, θ̂): a .nnet/.onnx/.pt file or `embedded`.",
)
@click.option(
    "--controller-normalization",
    type=click.Choice(["apply", "ignore"]),
    default="apply",
    show_default=True,
    help="NNet reading convention for --controller.",
)
@click.option(
    "--generator",
    "generator",
    default="embedded:supervised",
    show_default=True,
    help="Generator (z1, z2, p, θ) -> 128 pixels: a file or embedded:supervised|adversarial "
    "(the conventions options apply to a generator file).",
)
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Results (.npz).")
@click.option("--starts", type=click.IntRange(min=1), default=9, show_default=True, help="Number of starts.")
@click.option(
    "--p-range",
    nargs=2,
    type=float,
    default=(-8.0, 8.0),
    show_default=True,
    metavar="LO HI",
    help="Starting crosstrack errors, evenly spaced (m).",
)
@click.option("--theta0", type=float, default=0.0, show_default=True, help="Starting heading error (degrees).")
@click.option("--downtrack0", type=float, default=322.0, show_default=True, help="Starting downtrack (m).")
@click.option(
    "--duration",
    type=click.FloatRange(min=0.0, min_open=True),
    default=25.0,
    show_default=True,
    help="Seconds simulated (control every 1 s).",
)
@click.option("--latent-bound", type=click.FloatRange(min=0.0, min_open=True), default=0.8, show_default=True)
@click.option(
    "--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seeds the renderer and the latents."
)
@click.option("--image-scale", type=float, default=0.5, show_default=True, help="Image = scale · G + shift.")
@click.option("--image-shift", type=float, default=0.5, show_default=True)
@click.option("--figures/--no-figures", default=True, show_default=True, help="Write the PNG figures.")
@network_conventions
def cli(
    controller,
    controller_normalization,
    generator,
    out,
    starts,
    p_range,
    theta0,
    downtrack0,
    duration,
    latent_bound,
    seed,
    image_scale,
    image_shift,
    figures,
    nnet_normalization,
    input_scale,
):
    """Closed-loop trajectories on rendered vs generated images."""
    from verigan.simulate import generated_observer, rendered_observer, simulate

    if out.suffix != ".npz":
        raise InputError(f"--out {out}: expected a .npz path")
    if out.is_dir():
        raise InputError(f"--out {out}: cannot write (Is a directory)")
    require_finite(p_range=p_range, theta0=theta0, downtrack0=downtrack0, duration=duration, latent_bound=latent_bound)
    ctrl = load_controller(controller, controller_normalization)
    if ctrl.n_inputs != 128 or ctrl.n_outputs != 2:
        raise InputError(f"--controller {controller}: maps {ctrl.n_inputs} -> {ctrl.n_outputs}, expected 128 -> 2")
    gen = load_generator(generator, nnet_normalization, input_scale, image_scale, image_shift)
    if gen.n_inputs != 4 or gen.n_outputs != ctrl.n_inputs:
        raise InputError(
            f"--generator {generator}: maps {gen.n_inputs} -> {gen.n_outputs}, expected (z1, z2, p, θ) -> 128"
        )
    if gen.domain is not None:
        (p_lo, t_lo), (p_hi, t_hi) = gen.domain[0][2:], gen.domain[1][2:]
        if min(p_range) < p_lo or max(p_range) > p_hi or not t_lo <= theta0 <= t_hi:
            raise InputError(
                f"--p-range {p_range[0]:g} {p_range[1]:g} --theta0 {theta0:g}: starts outside the domain of "
                f"--generator {generator} (p ∈ [{p_lo:g}, {p_hi:g}] m, θ ∈ [{t_lo:g}, {t_hi:g}]°)"
            )
    p0 = np.linspace(p_range[0], p_range[1], starts)
    observers = {
        "rendered": rendered_observer(seed),
        "generated": generated_observer(gen, latent_bound=latent_bound, seed=seed),
    }
    runs = {
        name: simulate(ctrl, observe, p0, theta0, downtrack0, duration=duration) for name, observe in observers.items()
    }
    arrays = dict(
        time=runs["rendered"].time,
        control_time=runs["rendered"].control_time,
        p0=p0,
        theta0=theta0,
        downtrack0=downtrack0,
        latent_bound=latent_bound,
        seed=seed,
        controller=controller,
        generator=generator,
    )
    for name, t in runs.items():
        arrays.update({f"{name}_{field}": getattr(t, field) for field in FIELDS})
    write_npz(out, arrays)
    for name, t in runs.items():
        off = int(np.sum(np.any(np.abs(t.p) > 10.0, axis=1)))
        click.echo(
            f"{name}: {starts} starts, final |p| max {np.abs(t.p[:, -1]).max():.2f} m, "
            f"left the runway: {off}, "
            f"mean |p̂ − p| {np.mean(np.abs(t.p_hat - t.p_true)):.2f} m, "
            f"mean |θ̂ − θ| {np.mean(np.abs(t.theta_hat - t.theta_true)):.2f}°"
        )
    click.echo(f"wrote {out}")
    if figures:
        from verigan.report import simulate_figures as sf

        for suffix, fig in (("trajectories", sf.trajectories(runs)), ("predictions", sf.predictions(runs))):
            path = out.with_name(f"{out.stem}_{suffix}.png")
            fig.savefig(path, dpi=120)
            click.echo(f"wrote {path}")
