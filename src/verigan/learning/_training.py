"""Machinery shared by the trainers: training data, run directories (checkpoints, sample grids), export.

The trainers take a `RunDirectory` (or ``None``) instead of touching files themselves, so that the training
arithmetic stays testable in memory; checkpoints are written atomically (temporary file, then ``os.replace``).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from verigan._errors import InputError, StoreError
from verigan.networks import Network

CHECKPOINT = "checkpoint.pt"


@dataclass(frozen=True)
class TrainingData:
    """Rendered observations with their states.

    Arguments:
        states: ``(N, 3)`` float64 rows (p m, θ deg, downtrack m).
        images: ``(N, 8, 16)`` float32 in [0, 1] (the controller's convention).
    """

    states: np.ndarray
    images: np.ndarray

    def __post_init__(self):
        if self.states.ndim != 2 or self.states.shape[1] < 2:
            raise InputError(f"states must be (N, 3) rows (p, theta, downtrack), got shape {self.states.shape}")
        if self.images.shape[1:] != (8, 16) or self.images.shape[0] != self.states.shape[0]:
            raise InputError(
                f"images must be (N, 8, 16) with N = {self.states.shape[0]} states, got {self.images.shape}"
            )

    def __len__(self) -> int:
        return self.states.shape[0]


def read_training_data(path) -> TrainingData:
    """Read renders in the VerifyGAN HDF5 layout (`verigan.observations.datasets.read_h5`) for training.

    Beyond the reader's checks, refuses images outside [0, 1] (the controller's convention; the GAN maps
    them to [−1, 1] itself).
    """
    from verigan.observations.datasets import read_h5

    states, images = read_h5(path)
    if len(images) == 0:
        raise InputError(f"{path}: no images to train on (X_train and y_train are empty)")
    if images.min() < -1e-6 or images.max() > 1 + 1e-6:
        raise InputError(f"{path}: y_train values span [{images.min():g}, {images.max():g}], expected images in [0, 1]")
    return TrainingData(states, images)


class RunDirectory:
    """A training run's folder: ``checkpoint.pt`` (atomic), ``samples/*.png`` grids and exported files."""

    def __init__(self, path):
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"{self.path}: cannot create the output folder ({e.strerror})") from None

    def load_checkpoint(self) -> dict | None:
        """The last checkpoint, or ``None`` when there is none."""
        file = self.path / CHECKPOINT
        if not file.exists():
            return None
        try:
            return torch.load(file, map_location="cpu", weights_only=False)
        except Exception as e:
            raise StoreError(f"{file}: unreadable checkpoint ({e}); delete it to start over") from None

    def save_checkpoint(self, state: dict) -> None:
        atomic_torch_save(state, self.path / CHECKPOINT)

    def save_grid(self, name: str, images: np.ndarray, cols: int = 8) -> Path:
        """Write ``images`` (K, 8, 16) in [0, 1] as one PNG grid under ``samples/``."""
        out = self.path / "samples" / f"{name}.png"
        out.parent.mkdir(exist_ok=True)
        write_grid_png(images, out, cols=cols)
        return out


def atomic_torch_save(obj, path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_grid_png(images: np.ndarray, path, cols: int = 8, zoom: int = 4) -> None:
    """A grid of (K, 8, 16) images in [0, 1], each enlarged ``zoom`` times, with a 1-pixel grey border."""
    from PIL import Image

    images = np.clip(np.asarray(images, dtype=np.float64), 0.0, 1.0)
    k = images.shape[0]
    cols = max(1, min(cols, k))
    rows = -(-k // cols)
    h, w = 8 * zoom, 16 * zoom
    canvas = np.full((rows * (h + 1) + 1, cols * (w + 1) + 1), 0.5)
    for i in range(k):
        r, c = divmod(i, cols)
        big = np.kron(images[i], np.ones((zoom, zoom)))
        canvas[1 + r * (h + 1) : 1 + r * (h + 1) + h, 1 + c * (w + 1) : 1 + c * (w + 1) + w] = big
    Image.fromarray(np.round(canvas * 255).astype(np.uint8), mode="L").save(path)


def check_resume(checkpoint: dict, *, kind: str, config, seed: int, where: Path | None) -> None:
    """Refuse to resume from a checkpoint of another stage, configuration (apart from length) or seed."""
    place = f"{where}: " if where is not None else ""
    if checkpoint.get("kind") != kind:
        raise StoreError(f"{place}checkpoint is for {checkpoint.get('kind')!r}, not {kind!r}")
    ours = {k: v for k, v in asdict(config).items() if k not in ("epochs", "steps", "adversarial_epochs")}
    theirs = {k: v for k, v in checkpoint.get("config", {}).items() if k in ours}
    if theirs != ours or checkpoint.get("seed") != seed:
        raise StoreError(
            f"{place}checkpoint was made with other settings (seed {checkpoint.get('seed')}, {theirs}); "
            "use another --out folder or drop --resume"
        )


def mlp(sizes, *, generator: torch.Generator | None = None) -> nn.Sequential:
    """Linear/ReLU stack with orthogonal weights and zero biases (ReLU between layers, none at the end)."""
    layers: list[nn.Module] = []
    for k, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        with torch.random.fork_rng(devices=[]):  # nn's default init draws from the global generator
            layer = nn.Linear(n_in, n_out, dtype=torch.float32)
        nn.init.orthogonal_(layer.weight, generator=generator)
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def sequential_to_network(model: nn.Sequential, **transforms) -> Network:
    """The `Network` of an ``nn.Sequential`` of Linear and ReLU layers (float64 copies of the weights).

    ``transforms`` (input_offset, input_scale, output_offset, output_scale, domain) are passed to `Network`.
    """
    from verigan.networks import from_torch

    plain = from_torch(model)
    return Network(plain.weights, plain.biases, **transforms)


def batches(n: int, batch_size: int, generator: torch.Generator, *, drop_last: bool = True):
    """Index tensors of one shuffled epoch over ``n`` examples."""
    order = torch.randperm(n, generator=generator)
    stop = n - n % batch_size if drop_last and n >= batch_size else n
    return [order[i : i + batch_size] for i in range(0, stop, batch_size)]


def no_progress(stage: str, done: int, total: int, info: dict) -> None:
    """The default progress callback: does nothing."""
    del stage, done, total, info


def train_loop(
    *,
    kind: str,
    config,
    seed: int,
    total: int,
    state: dict,
    generator: torch.Generator,
    step,
    run: RunDirectory | None,
    resume: bool,
    progress,
    after=None,
) -> list[dict]:
    """Run ``step(epoch) -> info`` for epochs ``0 .. total-1``, checkpointing after each; resume if asked.

    ``state`` names the modules and optimizers whose ``state_dict`` make up a checkpoint, together with the
    random ``generator``; restoring all of them continues the run exactly where it stopped, so a resumed run
    gives the same weights as an uninterrupted one (same machine, same thread count). ``after(epoch)`` runs
    after each checkpoint (sample grids); ``progress(kind, done, total, info)`` last, so a callback
    that raises
    leaves a complete checkpoint behind.
    """
    start, history = 0, []
    if resume and run is not None:
        checkpoint = run.load_checkpoint()
        if checkpoint is not None:
            check_resume(checkpoint, kind=kind, config=config, seed=seed, where=run.path / CHECKPOINT)
            for name, obj in state.items():
                obj.load_state_dict(checkpoint["state"][name])
            generator.set_state(checkpoint["rng"])
            start, history = int(checkpoint["epoch"]), list(checkpoint["history"])
    for epoch in range(start, total):
        info = step(epoch)
        history.append(info)
        if run is not None:
            run.save_checkpoint(
                {
                    "kind": kind,
                    "config": asdict(config),
                    "seed": seed,
                    "epoch": epoch + 1,
                    "history": history,
                    "state": {name: obj.state_dict() for name, obj in state.items()},
                    "rng": generator.get_state(),
                }
            )
        if after is not None:
            after(epoch)
        progress(kind, epoch + 1, total, info)
    return history


def grid_inputs(rows: int = 8, cols: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Fixed (z, state) pairs for sample grids: one state per row, the same ``cols`` latents in every row.

    A mode-collapsed generator shows identical images along a row. States (p m, θ deg) span the state box.
    """
    rng = np.random.default_rng(0)
    z = rng.uniform(-0.8, 0.8, (cols, 2))
    p = np.linspace(-9.0, 9.0, rows)
    theta = np.linspace(25.0, -25.0, rows)
    zz = np.tile(z, (rows, 1))
    ss = np.repeat(np.stack([p, theta], axis=1), cols, axis=0)
    return torch.tensor(zz, dtype=torch.float32), torch.tensor(ss, dtype=torch.float32)
