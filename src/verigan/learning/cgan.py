"""The conditional DCGAN of the paper: G(z, s) → 8×16 image in [−1, 1] and D(image, s) → logit.

Generator: a dense map of the latent z (2-D, z ~ U[−1, 1]²) and a dense map of the state s/σ (σ = `STATE_STD`)
to 2×1 feature maps with ``channels/32`` and ``31·channels/32`` channels (paper: 16 and 496), concatenated to
2×1×channels, then batch-normalised transposed convolutions 2×1 → 4×2 → 8×4 → 8×8 → 8×16 with a tanh output.
Discriminator: s mapped by a dense layer to an 8×16 plane, stacked with the image as a second channel, seven
spectral-normalised convolutions with leaky ReLU 0.1 and a dense output. Orthogonal initialisation everywhere;
binary cross-entropy losses; Adam(β = 0.5, 0.99); orthogonal regularisation on the generator's weights.
The image convention is the generator's: g ∈ [−1, 1], the controller sees (g + 1)/2.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm

from verigan._errors import InputError, StoreError
from verigan.learning._training import (
    RunDirectory,
    TrainingData,
    atomic_torch_save,
    batches,
    grid_inputs,
    no_progress,
    train_loop,
)
from verigan.learning.profiles import LATENT_DIM, STATE_STD, GanConfig

GAN_FILE = "gan.pt"


def _orthogonal(module: nn.Module, generator: torch.Generator) -> None:
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.orthogonal_(m.weight, generator=generator)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class Generator(nn.Module):
    """G(z, s): latent (B, 2) and state (B, 2) (p m, θ deg) → images (B, 8, 16) in [−1, 1]."""

    state_std: torch.Tensor  # a buffer (register_buffer)

    def __init__(self, channels: int = 512, latent_dim: int = LATENT_DIM, *, generator=None):
        super().__init__()
        if channels % 32 or channels < 32:
            raise InputError(f"generator channels must be a positive multiple of 32, got {channels}")
        self.c_latent, self.c_state = channels // 32, channels - channels // 32
        self.latent = nn.Linear(latent_dim, 2 * self.c_latent)
        self.state = nn.Linear(2, 2 * self.c_state)
        self.register_buffer("state_std", torch.tensor(STATE_STD, dtype=torch.float32))
        c = channels
        self.body = nn.Sequential(
            nn.ConvTranspose2d(c, c // 2, (4, 4), stride=2, padding=1, bias=False),  # 4×2
            nn.BatchNorm2d(c // 2),
            nn.ReLU(),
            nn.ConvTranspose2d(c // 2, c // 4, (4, 4), stride=2, padding=1, bias=False),  # 8×4
            nn.BatchNorm2d(c // 4),
            nn.ReLU(),
            nn.ConvTranspose2d(c // 4, c // 8, (3, 4), stride=(1, 2), padding=1, bias=False),  # 8×8
            nn.BatchNorm2d(c // 8),
            nn.ReLU(),
            nn.ConvTranspose2d(c // 8, 1, (3, 4), stride=(1, 2), padding=1),  # 8×16
            nn.Tanh(),
        )
        if generator is not None:
            _orthogonal(self, generator)

    def forward(self, z: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        b = z.shape[0]
        hz = F.leaky_relu(self.latent(z), 0.2).reshape(b, self.c_latent, 2, 1)
        hs = self.state(state / self.state_std).reshape(b, self.c_state, 2, 1)
        return self.body(torch.cat([hz, hs], dim=1)).reshape(b, 8, 16)


class Discriminator(nn.Module):
    """D(image, s): images (B, 8, 16) in [−1, 1] and state (B, 2) (p m, θ deg) → logits (B,)."""

    state_std: torch.Tensor  # a buffer (register_buffer)

    def __init__(self, width: int = 64, *, generator=None):
        super().__init__()
        w = width
        state = nn.Linear(2, 8 * 16)
        self.register_buffer("state_std", torch.tensor(STATE_STD, dtype=torch.float32))
        specs = [  # (in, out, kernel, stride): 8×16 → 4×8 → 2×4 → 1×2
            (2, w, 3, 1),
            (w, w, 4, 2),
            (w, 2 * w, 3, 1),
            (2 * w, 2 * w, 4, 2),
            (2 * w, 4 * w, 3, 1),
            (4 * w, 4 * w, 4, 2),
            (4 * w, 8 * w, 3, 1),
        ]
        convs = [nn.Conv2d(i, o, k, stride=s, padding=1) for i, o, k, s in specs]
        self.out = nn.Linear(8 * w * 2, 1)
        if generator is not None:  # before spectral_norm, which starts its power iteration from these weights
            for m in (state, *convs, self.out):
                _orthogonal(m, generator)
        self.state = spectral_norm(state)
        self.convs = nn.ModuleList(spectral_norm(c) for c in convs)

    def forward(self, image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        b = image.shape[0]
        plane = self.state(state / self.state_std).reshape(b, 1, 8, 16)
        h = torch.cat([plane, image.reshape(b, 1, 8, 16)], dim=1)
        for conv in self.convs:
            h = F.leaky_relu(conv(h), 0.1)
        return self.out(h.reshape(b, -1)).reshape(b)


def orthogonal_regularizer(module: nn.Module) -> torch.Tensor:
    """Σ ‖W Wᵀ − I‖²_F over the weight matrices of ``module`` (convolutions as (out-or-in, rest) matrices).

    The smaller Gram matrix is used, so the term is zero exactly when W has orthonormal rows or columns.
    """
    total = torch.zeros(())
    for name, p in module.named_parameters():
        if p.ndim < 2 or not name.endswith("weight"):
            continue
        w = p.reshape(p.shape[0], -1)
        gram = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
        total = total + torch.sum((gram - torch.eye(gram.shape[0])) ** 2)
    return total


def build_gan(config: GanConfig, *, seed: int) -> tuple[Generator, Discriminator]:
    """G and D with orthogonal weights; the seed also fixes spectral normalisation's initial vectors."""
    generator = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        # nn defaults and spectral_norm's first vectors come from the global generator: seed it,
        # then restore it
        torch.manual_seed(seed)
        g = Generator(config.g_channels, generator=generator)
        d = Discriminator(config.d_width, generator=generator)
    return g, d


@dataclass(frozen=True)
class GanResult:
    """A trained conditional GAN and its per-epoch mean losses."""

    generator: Generator
    discriminator: Discriminator
    config: GanConfig
    history: tuple[dict, ...]


def _bce(logits: torch.Tensor, target: float) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, target))


def gan_step(g, d, opt_g, opt_d, x, s, generator, *, orthogonal_reg: float, g_input=None):
    """One discriminator step and one generator step; returns (d_loss, g_loss) as floats.

    ``g_input(z, s)`` makes the generator's input (default ``(z, s)``, the DCGAN); images are in [−1, 1].
    """
    call = (lambda z, s: g(z, s)) if g_input is None else (lambda z, s: g(g_input(z, s)).reshape(-1, 8, 16))
    b = x.shape[0]
    z = torch.rand(b, LATENT_DIM, generator=generator) * 2 - 1
    with torch.no_grad():
        fake = call(z, s)
    d_loss = _bce(d(x, s), 1.0) + _bce(d(fake, s), 0.0)
    opt_d.zero_grad()
    d_loss.backward()
    opt_d.step()
    z = torch.rand(b, LATENT_DIM, generator=generator) * 2 - 1
    g_adv = _bce(d(call(z, s), s), 1.0)
    g_loss = g_adv + orthogonal_reg * orthogonal_regularizer(g) if orthogonal_reg else g_adv
    opt_g.zero_grad()
    g_loss.backward()
    opt_g.step()
    return float(d_loss.detach()), float(g_adv.detach())


def train_gan(
    data: TrainingData,
    config: GanConfig,
    *,
    seed: int = 0,
    run: RunDirectory | None = None,
    resume: bool = False,
    progress=no_progress,
) -> GanResult:
    """Train the conditional DCGAN on rendered images (states p m, θ deg).

    Each step trains D on a real batch and on G(z, s) with the batch's own states, then G against D;
    z ~ U[−1, 1]² from one ``torch.Generator`` seeded by ``seed``, which also orders the batches. Checkpoints
    go to ``run`` each epoch, with a sample grid every ``config.grid_every`` epochs (rows: states,
    columns: z).
    """
    g, d = build_gan(config, seed=seed)
    generator = torch.Generator().manual_seed(seed + 2)
    opt_g = torch.optim.Adam(g.parameters(), lr=config.lr, betas=config.betas)
    opt_d = torch.optim.Adam(d.parameters(), lr=config.d_lr or config.lr, betas=config.betas)
    opt_pre = torch.optim.Adam(g.parameters(), lr=config.pretrain_lr, betas=config.betas)
    x_all = torch.tensor(data.images * 2 - 1, dtype=torch.float32)
    s_all = torch.tensor(data.states[:, :2], dtype=torch.float32)
    total = config.pretrain_epochs + config.epochs

    def pretrain() -> dict:
        g.train()
        l1_sum, count = 0.0, 0
        for idx in batches(len(data), config.batch_size, generator):
            z = torch.rand(len(idx), LATENT_DIM, generator=generator) * 2 - 1
            loss = torch.mean(torch.abs(g(z, s_all[idx]) - x_all[idx]))
            opt_pre.zero_grad()
            loss.backward()
            opt_pre.step()
            l1_sum, count = l1_sum + float(loss.detach()), count + 1
        return {"pretrain_l1": l1_sum / max(count, 1)}

    def step(epoch: int) -> dict:
        if epoch < config.pretrain_epochs:
            return pretrain()
        g.train()
        d.train()
        d_sum, g_sum, count = 0.0, 0.0, 0
        for idx in batches(len(data), config.batch_size, generator):
            dl, gl = gan_step(
                g, d, opt_g, opt_d, x_all[idx], s_all[idx], generator, orthogonal_reg=config.orthogonal_reg
            )
            d_sum, g_sum, count = d_sum + dl, g_sum + gl, count + 1
        return {"d_loss": d_sum / max(count, 1), "g_loss": g_sum / max(count, 1)}

    def after(epoch: int) -> None:
        if run is not None and ((epoch + 1) % config.grid_every == 0 or epoch + 1 == total):
            run.save_grid(f"gan_epoch_{epoch + 1:04d}", sample_grid(g))

    history = train_loop(
        kind="gan",
        config=config,
        seed=seed,
        total=total,
        state={"generator": g, "discriminator": d, "opt_g": opt_g, "opt_d": opt_d, "opt_pre": opt_pre},
        generator=generator,
        step=step,
        run=run,
        resume=resume,
        progress=progress,
        after=after,
    )
    g.eval()
    d.eval()
    return GanResult(g, d, config, tuple(history))


def sample_grid(g: Generator) -> np.ndarray:
    """The fixed sample grid (`grid_inputs`) through G in eval mode, as (64, 8, 16) images in [0, 1]."""
    z, s = grid_inputs()
    was_training = g.training
    g.eval()
    with torch.no_grad():
        images = (g(z, s).numpy() + 1) / 2
    g.train(was_training)
    return images


def save_gan(result: GanResult, path) -> None:
    """Write G, D (state dicts) and the config to ``path`` (atomic)."""
    atomic_torch_save(
        {
            "config": asdict(result.config),
            "generator": result.generator.state_dict(),
            "discriminator": result.discriminator.state_dict(),
            "history": list(result.history),
        },
        Path(path),
    )


def load_gan(path) -> GanResult:
    """Read a GAN written by `save_gan` (a file, or a ``verigan train gan`` output folder); eval mode."""
    path = Path(path)
    if path.is_dir():
        path = path / GAN_FILE
    if not path.exists():
        raise InputError(f"{path}: no trained GAN here (run `verigan train gan --out DIR` first)")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
        stored: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in saved["config"].items()}
        config = GanConfig(**stored)
        with torch.random.fork_rng(devices=[]):
            g, d = Generator(config.g_channels), Discriminator(config.d_width)
        g.load_state_dict(saved["generator"])
        d.load_state_dict(saved["discriminator"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise StoreError(f"{path}: not a verigan GAN file ({e})") from None
    g.eval()
    d.eval()
    return GanResult(g, d, config, tuple(saved.get("history", ())))


def copy_discriminator(d: Discriminator) -> Discriminator:
    """An independent copy of D (the adversarial MLP keeps training its own)."""
    return copy.deepcopy(d)
