"""MLP generators for verification: G_MLP(z1, z2, p/σ_p, θ/σ_θ) → 128 pixels in the generator's [−1, 1].

Two ways to train the same MLP (4 → 256×4 → 128, ReLU), as in the paper:

* supervised — distil the conditional DCGAN: minimise mean |G_DCGAN(z, s) − G_MLP(z, s)| − λ·D(G_MLP(z, s), s)
  (mean over pixels and batch; D the pretrained discriminator's probability σ(logit), frozen; λ = 7e-3),
  z ~ U[−1, 1]² and s uniform on the state box. D is the probability, not the logit: the logit is unbounded,
  and pushing the MLP's (unbounded) output far from every image raises it faster than the L1 term grows, so
  training diverges. Teacher outputs are computed once into a cache: the DCGAN's forward pass is not paid at
  every step.
* adversarial — train the MLP as a GAN generator against a copy of the pretrained discriminator.

The exported `Network` takes physical inputs (z1, z2, p m, θ deg): the state scaling is its input
transform (input_scale (1, 1, σ_p, σ_θ)) and its domain is [−1, 1]² × [−11, 11] × [−30, 30], so an
NNet written from it loads correctly with standard ``apply`` normalisation — and, since its means
are 0, equally with ``ignore`` plus ``--input-scale 1 1 σ_p σ_θ``. Output: g ∈ [−1, 1]-convention
pixels (8×16 row-major); the controller's image is (g + 1)/2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from verigan._errors import InputError
from verigan.learning._training import (
    RunDirectory,
    TrainingData,
    batches,
    grid_inputs,
    mlp,
    no_progress,
    sequential_to_network,
    train_loop,
)
from verigan.learning.cgan import GanResult, copy_discriminator, gan_step
from verigan.learning.profiles import (
    LATENT_DIM,
    STATE_LOWER,
    STATE_STD,
    STATE_UPPER,
    DistillConfig,
    GanConfig,
)
from verigan.networks import Network

MODES = ("supervised", "adversarial")
_STD = torch.tensor(STATE_STD, dtype=torch.float32)


@dataclass(frozen=True)
class DistillResult:
    """A trained MLP generator: the torch model (normalised inputs), its exported `Network`,
    per-epoch losses."""

    model: nn.Sequential
    network: Network
    mode: str
    history: tuple[dict, ...]


def build_mlp_generator(config: DistillConfig, *, generator: torch.Generator) -> nn.Sequential:
    """The MLP generator with orthogonal initial weights: (z1, z2, p/σ_p, θ/σ_θ) → 128 pixels."""
    return mlp((LATENT_DIM + 2, *config.hidden, 128), generator=generator)


def mlp_inputs(z: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """(B, 2) latents and (B, 2) states (p m, θ deg) → the MLP's (B, 4) inputs (z1, z2, p/σ_p, θ/σ_θ)."""
    return torch.cat([z, state / _STD], dim=1)


def generator_network(model: nn.Sequential) -> Network:
    """Export with the state scaling as input transform and the training box as domain (see module doc)."""
    lower = np.array([-1.0, -1.0, *STATE_LOWER])
    upper = np.array([1.0, 1.0, *STATE_UPPER])
    return sequential_to_network(model, input_scale=np.array([1.0, 1.0, *STATE_STD]), domain=(lower, upper))


def sample_inputs(n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` latents z ~ U[−1, 1]² and states s ~ U(state box) (p m, θ deg), as (n, 2) tensors."""
    z = torch.rand(n, LATENT_DIM, generator=generator) * 2 - 1
    lo, hi = torch.tensor(STATE_LOWER), torch.tensor(STATE_UPPER)
    s = lo + (hi - lo) * torch.rand(n, 2, generator=generator)
    return z, s


def teacher_cache(gan: GanResult, n: int, generator: torch.Generator, *, chunk: int = 4096):
    """The DCGAN's outputs on ``n`` sampled (z, s), in eval mode: (z (n, 2), s (n, 2), images (n, 128))."""
    z, s = sample_inputs(n, generator)
    g = gan.generator
    g.eval()
    with torch.no_grad():
        images = torch.cat([g(z[i : i + chunk], s[i : i + chunk]).reshape(-1, 128) for i in range(0, n, chunk)])
    return z, s, images


def distill(
    gan: GanResult,
    config: DistillConfig,
    *,
    mode: str = "supervised",
    data: TrainingData | None = None,
    seed: int = 0,
    run: RunDirectory | None = None,
    resume: bool = False,
    progress=no_progress,
) -> DistillResult:
    """Train the MLP generator from a trained conditional GAN.

    Arguments:
        gan: the trained DCGAN (teacher generator and discriminator).
        config: MLP widths, steps (supervised) or epochs (adversarial), batch size, learning rates,
        λ, cache size.
        mode: ``"supervised"`` (teacher L1 − λ·D) or ``"adversarial"`` (GAN training against a copy
        of D; needs
            ``data``, the real images).
        seed: seeds the MLP's initial weights, the cache and the batches.
        run, resume, progress: as in `verigan.learning.controller.train_controller`; the supervised mode
            checkpoints every ``config.checkpoint_every`` steps, the adversarial mode every epoch.

    Returns:
        The MLP, its `Network` on physical inputs (z1, z2, p m, θ deg) and per-chunk mean losses.
    """
    if mode not in MODES:
        raise InputError(f"distillation mode must be one of {', '.join(MODES)}, not {mode!r}")
    generator = torch.Generator().manual_seed(seed)
    model = build_mlp_generator(config, generator=generator)
    if mode == "supervised":
        history = _supervised(gan, model, config, seed, generator, run, resume, progress)
    else:
        if data is None:
            raise InputError("adversarial distillation needs the training images (`data`)")
        history = _adversarial(gan, model, config, data, seed, generator, run, resume, progress)
    return DistillResult(model, generator_network(model), mode, tuple(history))


def _frozen_discriminator(gan: GanResult) -> nn.Module:
    d = copy_discriminator(gan.discriminator)
    d.eval()  # eval: spectral normalisation uses its stored vectors, no power-iteration update
    for p in d.parameters():
        p.requires_grad_(False)
    return d


def _supervised(gan, model, config, seed, generator, run, resume, progress):
    d = _frozen_discriminator(gan)
    cache_z, cache_s, cache_y = teacher_cache(gan, config.cache_size, generator)
    cache_x = mlp_inputs(cache_z, cache_s)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    chunks = -(-config.steps // config.checkpoint_every)

    def step(chunk: int) -> dict:
        model.train()
        n_steps = min(config.checkpoint_every, config.steps - chunk * config.checkpoint_every)
        l1_sum, d_sum = 0.0, 0.0
        for _ in range(n_steps):
            idx = torch.randint(config.cache_size, (config.batch_size,), generator=generator)
            out = model(cache_x[idx])
            l1 = torch.mean(torch.abs(out - cache_y[idx]))
            d_term = torch.mean(torch.sigmoid(d(out.reshape(-1, 8, 16), cache_s[idx])))
            loss = l1 - config.lam * d_term
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            l1_sum, d_sum = l1_sum + float(l1.detach()), d_sum + float(d_term.detach())
        return {"l1": l1_sum / max(n_steps, 1), "d_prob": d_sum / max(n_steps, 1)}

    return train_loop(
        kind="distill-supervised",
        config=config,
        seed=seed,
        total=chunks,
        state={"model": model, "optimizer": optimizer},
        generator=generator,
        step=step,
        run=run,
        resume=resume,
        progress=progress,
        after=_grids(model, run, chunks, "supervised"),
    )


def _adversarial(gan, model, config, data, seed, generator, run, resume, progress):
    d = copy_discriminator(gan.discriminator)
    for p in d.parameters():
        p.requires_grad_(True)
    betas = GanConfig().betas
    opt_g = torch.optim.Adam(model.parameters(), lr=config.adversarial_lr, betas=betas)
    opt_d = torch.optim.Adam(d.parameters(), lr=config.adversarial_lr, betas=betas)
    x_all = torch.tensor(data.images * 2 - 1, dtype=torch.float32)
    s_all = torch.tensor(data.states[:, :2], dtype=torch.float32)
    reg = gan.config.orthogonal_reg

    def step(epoch: int) -> dict:
        del epoch
        model.train()
        d.train()
        d_sum, g_sum, count = 0.0, 0.0, 0
        for idx in batches(len(data), config.batch_size, generator):
            dl, gl = gan_step(
                model,
                d,
                opt_g,
                opt_d,
                x_all[idx],
                s_all[idx],
                generator,
                orthogonal_reg=reg,
                g_input=mlp_inputs,
            )
            d_sum, g_sum, count = d_sum + dl, g_sum + gl, count + 1
        return {"d_loss": d_sum / max(count, 1), "g_loss": g_sum / max(count, 1)}

    return train_loop(
        kind="distill-adversarial",
        config=config,
        seed=seed,
        total=config.adversarial_epochs,
        state={"model": model, "discriminator": d, "opt_g": opt_g, "opt_d": opt_d},
        generator=generator,
        step=step,
        run=run,
        resume=resume,
        progress=progress,
        after=_grids(model, run, config.adversarial_epochs, "adversarial"),
    )


def _grids(model, run, total, mode):
    def after(epoch: int) -> None:
        if run is not None and ((epoch + 1) % max(total // 10, 1) == 0 or epoch + 1 == total):
            run.save_grid(f"{mode}_{epoch + 1:04d}", mlp_sample_grid(model))

    return after


def mlp_sample_grid(model: nn.Sequential) -> np.ndarray:
    """The fixed sample grid through an MLP generator, as (64, 8, 16) images in [0, 1]."""
    z, s = grid_inputs()
    with torch.no_grad():
        return (model(mlp_inputs(z, s)).reshape(-1, 8, 16).numpy() + 1) / 2
