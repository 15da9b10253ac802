"""The TinyTaxiNet image controller: 128 → 16 → 8 → 8 → 2 ReLU network from an 8×16 image to (p̂ m, θ̂ deg).

Trained by mean-squared error on (p/σ_p, θ/σ_θ) so that both outputs weigh alike; the σ are folded
into the last layer on export, so the exported `Network` reads images in [0, 1] (flattened row-
major) and outputs metres and degrees with no header transforms, like the published
TinyTaxiNet.nnet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from verigan.learning._training import (
    RunDirectory,
    TrainingData,
    batches,
    mlp,
    no_progress,
    sequential_to_network,
    train_loop,
)
from verigan.learning.profiles import STATE_STD, ControllerConfig
from verigan.networks import Network

N_PIXELS = 128


@dataclass(frozen=True)
class ControllerResult:
    """A trained controller: the torch model (normalised outputs), its exported `Network`,
    per-epoch losses."""

    model: nn.Sequential
    network: Network
    history: tuple[dict, ...]


def build_controller(config: ControllerConfig, *, generator: torch.Generator) -> nn.Sequential:
    """TinyTaxiNet with orthogonal initial weights drawn from ``generator``."""
    return mlp((N_PIXELS, *config.hidden, 2), generator=generator)


def controller_network(model: nn.Sequential) -> Network:
    """Export: σ folded into the last layer; domain [0, 1]^128 (images), outputs (p̂ m, θ̂ deg)."""
    raw = sequential_to_network(model)
    return raw.then_affine(np.diag(STATE_STD)).with_domain(np.zeros(N_PIXELS), np.ones(N_PIXELS))


def train_controller(
    data: TrainingData,
    config: ControllerConfig,
    *,
    seed: int = 0,
    run: RunDirectory | None = None,
    resume: bool = False,
    progress=no_progress,
) -> ControllerResult:
    """Train TinyTaxiNet on rendered images to predict (p, θ).

    Arguments:
        data: images (N, 8, 16) in [0, 1] and states (N, 3); columns p (m) and θ (deg) are the targets.
        config: epochs, batch size, learning rate, hidden widths.
        seed: seeds the initial weights and the batch order (one ``torch.Generator``).
        run: where checkpoints go (each epoch); ``None`` keeps everything in memory.
        resume: continue from ``run``'s checkpoint, giving the weights an uninterrupted run would give.
        progress: ``progress("controller", epoch, epochs, {"loss": ...})``.

    Returns:
        The trained model, its `Network` (images → p̂ m, θ̂ deg) and the per-epoch mean training loss.
    """
    generator = torch.Generator().manual_seed(seed)
    model = build_controller(config, generator=generator)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    x = torch.tensor(data.images.reshape(len(data), N_PIXELS), dtype=torch.float32)
    y = torch.tensor(data.states[:, :2] / np.asarray(STATE_STD), dtype=torch.float32)

    def step(epoch: int) -> dict:
        del epoch
        model.train()
        total, count = 0.0, 0
        for idx in batches(len(data), config.batch_size, generator):
            loss = torch.mean((model(x[idx]) - y[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total, count = total + float(loss.detach()) * len(idx), count + len(idx)
        return {"loss": total / max(count, 1)}

    history = train_loop(
        kind="controller",
        config=config,
        seed=seed,
        total=config.epochs,
        state={"model": model, "optimizer": optimizer},
        generator=generator,
        step=step,
        run=run,
        resume=resume,
        progress=progress,
    )
    return ControllerResult(model, controller_network(model), tuple(history))


def controller_mae(network: Network, data: TrainingData) -> tuple[float, float]:
    """Mean absolute error (p m, θ deg) of a controller `Network` on images in [0, 1]."""
    pred = network.evaluate(data.images.reshape(len(data), N_PIXELS).astype(np.float64))
    err = np.abs(pred - data.states[:, :2])
    return float(err[:, 0].mean()), float(err[:, 1].mean())
