"""``verigan train``: train the controller, the conditional GAN and the MLP generators (torch).

Each subcommand reads a VerifyGAN-layout HDF5 file (``--data``), writes into ``--out``: a checkpoint after
every epoch (or chunk of steps), sample grids under ``samples/``, the exported networks and ``record.json``
(command, seed, data checksum, code version, input conventions). ``--resume`` continues from the checkpoint.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import subprocess
import time
from dataclasses import asdict
from pathlib import Path

import click

from verigan.learning.profiles import PROFILES


def _common(f):
    f = _needs_torch(f)
    f = click.option("--threads", type=click.IntRange(1, 64), default=2, show_default=True, help="torch threads.")(f)
    f = click.option("--resume", is_flag=True, help="Continue from the checkpoint in --out.")(f)
    f = click.option("--seed", type=int, default=0, show_default=True, help="Seed of weights, batches, latents.")(f)
    f = click.option(
        "--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output folder."
    )(f)
    f = click.option(
        "--data",
        "data",
        required=True,
        type=click.Path(dir_okay=False, path_type=Path),
        help="Training renders (HDF5: X_train (N, 3) states, y_train (N, 8, 16) images in [0, 1]).",
    )(f)
    f = click.option(
        "--profile",
        type=click.Choice(list(PROFILES)),
        default="cpu",
        show_default=True,
        help="paper: Table I (GPU); cpu: scaled to a 2-core CPU; smoke: seconds, for tests.",
    )(f)
    return f


def _needs_torch(f):
    """Run ``f`` only where torch imports; otherwise one line saying how to get it (``--help`` still works)."""

    @functools.wraps(f)
    def command(*args, **kwargs):
        from verigan.networks.torch import require_torch

        require_torch("verigan train")
        return f(*args, **kwargs)

    return command


@click.group()
def cli():
    """Train the controller, the conditional GAN and the MLP generators."""


@cli.command()
@_common
def controller(profile, data, out, seed, resume, threads):
    """Train TinyTaxiNet (128 -> 16 -> 8 -> 8 -> 2) on rendered images; export NNet and ONNX."""
    from verigan.learning import (
        RunDirectory,
        controller_mae,
        get_profile,
        read_training_data,
        train_controller,
    )
    from verigan.networks import save_nnet, save_onnx

    _threads(threads)
    config = get_profile(profile).controller
    training = read_training_data(data)
    run = RunDirectory(out)
    with _Progress() as progress:
        result = train_controller(training, config, seed=seed, run=run, resume=resume, progress=progress)
    nnet_file, onnx_file = run.path / "controller.nnet", run.path / "controller.onnx"
    save_nnet(
        result.network,
        nnet_file,
        comment="verigan TinyTaxiNet controller: image in [0,1] (8x16 row-major) -> (p m, theta deg)",
    )
    save_onnx(result.network, onnx_file)
    mae = controller_mae(result.network, training)
    _write_record(
        run.path,
        stage="controller",
        profile=profile,
        config=config,
        seed=seed,
        data=data,
        n_data=len(training),
        files=[nnet_file, onnx_file],
        conventions={
            "input": "8x16 image in [0, 1], flattened row-major (128 values)",
            "output": "(p m, theta deg)",
            "nnet_header": "identity normalisation, input domain [0, 1]^128: load with normalization apply",
        },
        results={
            "final_loss": result.history[-1]["loss"],
            "train_mae_p_m": mae[0],
            "train_mae_theta_deg": mae[1],
        },
    )
    click.echo(f"wrote {nnet_file}, {onnx_file}; training MAE p {mae[0]:.3f} m, theta {mae[1]:.3f} deg")


@cli.command()
@_common
def gan(profile, data, out, seed, resume, threads):
    """Train the conditional DCGAN (generator and spectral-normalised discriminator)."""
    from verigan.learning import RunDirectory, get_profile, read_training_data, save_gan, train_gan
    from verigan.learning.cgan import GAN_FILE

    _threads(threads)
    config = get_profile(profile).gan
    training = read_training_data(data)
    run = RunDirectory(out)
    with _Progress() as progress:
        result = train_gan(training, config, seed=seed, run=run, resume=resume, progress=progress)
    gan_file = run.path / GAN_FILE
    save_gan(result, gan_file)
    _write_record(
        run.path,
        stage="gan",
        profile=profile,
        config=config,
        seed=seed,
        data=data,
        n_data=len(training),
        files=[gan_file],
        conventions={
            "generator": "G(z, s): z in [-1, 1]^2, s = (p m, theta deg), scaled by 1/sigma inside; output in [-1, 1]",
            "state_std": list(_state_std()),
        },
        results={"final": result.history[-1] if result.history else {}},
    )
    click.echo(f"wrote {gan_file}")


@cli.command()
@_common
@click.option("--gan", "gan_dir", required=True, type=click.Path(path_type=Path), help="A `train gan` --out.")
@click.option("--mode", type=click.Choice(["supervised", "adversarial"]), default="supervised", show_default=True)
def distill(profile, data, out, seed, resume, threads, gan_dir, mode):
    """Train the MLP generator (4 -> 256x4 -> 128) from the DCGAN: supervised or adversarial."""
    from verigan.learning import RunDirectory, get_profile, load_gan, read_training_data
    from verigan.learning import distill as distill_mlp
    from verigan.networks import save_nnet

    _threads(threads)
    config = get_profile(profile).distill
    trained = load_gan(gan_dir)
    training = read_training_data(data) if mode == "adversarial" else None
    run = RunDirectory(out)
    with _Progress() as progress:
        result = distill_mlp(
            trained, config, mode=mode, data=training, seed=seed, run=run, resume=resume, progress=progress
        )
    nnet_file = run.path / f"generator_{mode}.nnet"
    save_nnet(
        result.network,
        nnet_file,
        comment=f"verigan {mode} MLP generator: inputs (z1, z2, p m, theta deg), state scaling in the header "
        "(load with normalization apply); output 8x16 row-major in [-1, 1], image = (g + 1) / 2",
    )
    _write_record(
        run.path,
        stage=f"distill-{mode}",
        profile=profile,
        config=config,
        seed=seed,
        data=data if mode == "adversarial" else None,
        n_data=len(training) if training is not None else None,
        files=[nnet_file],
        conventions=generator_conventions(),
        results={"final": result.history[-1] if result.history else {}, "gan": str(gan_dir)},
    )
    click.echo(f"wrote {nnet_file}")


def generator_conventions() -> dict:
    """The input and output conventions of an exported MLP generator, for its record."""
    sp, st = _state_std()
    return {
        "inputs": "(z1, z2, p m, theta deg); z in [-1, 1]^2 in training, [-0.8, 0.8]^2 for verification",
        "nnet_header": f"means 0, ranges (1, 1, {sp!r}, {st!r}), domain [-1, 1]^2 x [-11, 11] x [-30, 30]: "
        "load with normalization apply (or ignore + --input-scale 1 1 sigma_p sigma_theta, same function)",
        "output": "128 pixels (8x16 row-major) in the generator's [-1, 1]; controller image = (g + 1) / 2",
    }


def _state_std():
    from verigan.learning.profiles import STATE_STD

    return STATE_STD


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)


def code_version() -> str:
    """The git commit of the checkout verigan runs from, or "unknown".

    ``-dirty`` is added when the training code itself (``learning``, ``networks``, this file) has uncommitted
    changes; other packages do not take part in training.
    """
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "../learning", "../networks", "train.py"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def _command_line() -> str:
    """The running subcommand with its options, as one command line (for the record)."""
    ctx = click.get_current_context()
    parts = [ctx.command_path.replace(ctx.find_root().info_name or "verigan", "verigan", 1)]
    for name, value in ctx.params.items():
        flag = "--" + name.replace("_", "-") if name != "gan_dir" else "--gan"
        if isinstance(value, bool):
            parts += [flag] if value else []
        else:
            parts += [flag, str(value)]
    return " ".join(parts)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _data_record(path: Path, n: int) -> dict:
    """The training file: path, sha256, size, and the renderer parameters it was rendered with (when it says)."""
    from verigan.observations.datasets import read_renderer_sha256

    return {"path": str(path), "sha256": _sha256(path), "n": n, "renderer_params_sha256": read_renderer_sha256(path)}


def _write_record(folder: Path, *, stage, profile, config, seed, data, n_data, files, conventions, results):
    import torch

    import verigan

    record = {
        "stage": stage,
        "command": _command_line(),
        "profile": profile,
        "config": asdict(config),
        "seed": seed,
        "data": None if data is None else _data_record(Path(data), n_data),
        "code_version": code_version(),
        "verigan": verigan.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "files": {Path(f).name: _sha256(Path(f)) for f in files},
        "conventions": conventions,
        "results": results,
    }
    (folder / "record.json").write_text(json.dumps(record, indent=2) + "\n")


class _Progress:
    """A rich progress bar fed by the trainers' ``progress(stage, done, total, info)`` callback."""

    def __enter__(self):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        console = Console(stderr=True)
        self._lines = not console.is_terminal  # in a log file: one plain line per epoch instead of a bar
        self._start = time.perf_counter()
        self._progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            console=console,
            transient=False,
            disable=self._lines,
        )
        self._progress.__enter__()
        self._tasks = {}
        return self

    def __call__(self, stage: str, done: int, total: int, info: dict) -> None:
        if stage not in self._tasks:
            self._tasks[stage] = self._progress.add_task(stage, total=total, info="")
        text = "  ".join(f"{k} {v:.4g}" for k, v in info.items())
        if self._lines:
            click.echo(f"{stage} {done}/{total}  {text}  ({time.perf_counter() - self._start:.0f} s)", err=True)
        self._progress.update(self._tasks[stage], completed=done, info=text)

    def __exit__(self, *exc):
        return self._progress.__exit__(*exc)
