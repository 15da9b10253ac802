"""Training profiles: the sizes, epochs and learning rates of each training stage, as frozen data.

``paper`` follows Table I of Katz et al. (DASC 2021): 10,000 examples, batch 256, learning rate 7e-4,
750 epochs of the full-width conditional DCGAN; meant for a GPU. ``cpu`` is what made the shipped
weights on a shared 2-core CPU (time per stage: bench/README.md). ``smoke`` runs the
whole chain in seconds with tiny widths, for tests and quick checks.

Why ``cpu`` is what it is: a warm start of G by L1 (``pretrain_epochs``), then adversarial epochs with G frozen
(``lr = 0``: only D learns, which is what distillation needs), because the paper's recipe alone lost to the
discriminator on a CPU budget and G's adversarial updates shifted its images near the centreline (the figures:
bench/README.md, "The training profile ``cpu``").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from verigan._errors import InputError

STATE_STD = (6.366468343804353, 17.248858791583547)
"""(σ_p m, σ_θ deg): std of U[−11, 11] and U[−30, 30] (approx.); generator state inputs are divided
by these."""

STATE_LOWER = (-11.0, -30.0)
STATE_UPPER = (11.0, 30.0)
"""The state box the generators are trained on: p ∈ [−11, 11] m, θ ∈ [−30, 30] deg."""

LATENT_DIM = 2
"""Latent dimension of every generator; z ~ U[−1, 1]² in training ([−0.8, 0.8]² is the verification box)."""


@dataclass(frozen=True)
class ControllerConfig:
    """TinyTaxiNet training: 128 → hidden → 2, ReLU, mean-squared error on (p/σ_p, θ/σ_θ), Adam."""

    epochs: int = 200
    batch_size: int = 256
    lr: float = 1e-3
    hidden: tuple[int, ...] = (16, 8, 8)


@dataclass(frozen=True)
class GanConfig:
    """Conditional DCGAN training (binary cross-entropy, Adam(β = 0.5, 0.99), orthogonal regulariser on G).

    ``g_channels`` is the channel count of the 2×1 map the generator starts from (paper: 512 = 16
    latent + 496 state); ``d_width`` the first discriminator width (paper: 64, doubling to 512).
    ``d_lr`` is the discriminator's learning rate (``None``: the same as ``lr``).
    ``pretrain_epochs`` (not in the paper; 0 there) first fit G alone by mean |G(z, s) − image| with
    random z, so that the adversarial epochs start from a generator that already follows the state:
    on a CPU budget the adversarial game alone does not get there (the discriminator separates by
    texture long before G learns the conditioning).
    """

    epochs: int = 750
    batch_size: int = 256
    lr: float = 7e-4
    d_lr: float | None = None
    betas: tuple[float, float] = (0.5, 0.99)
    g_channels: int = 512
    d_width: int = 64
    orthogonal_reg: float = 1e-4
    grid_every: int = 10
    pretrain_epochs: int = 0
    pretrain_lr: float = 7e-4


@dataclass(frozen=True)
class DistillConfig:
    """MLP generator training from the DCGAN: supervised (L1 to cached teacher − λ·D) or adversarial.

    Supervised: ``steps`` Adam steps at ``lr`` on minibatches of a cache of ``cache_size`` teacher outputs
    G_DCGAN(z, s) with z ~ U[−1, 1]², s ~ U(state box). Adversarial: ``adversarial_epochs`` GAN
    epochs over the
    data against a copy of the pretrained discriminator.
    """

    hidden: tuple[int, ...] = (256, 256, 256, 256)
    steps: int = 20000
    batch_size: int = 256
    lr: float = 1e-3
    lam: float = 7e-3
    cache_size: int = 200_000
    checkpoint_every: int = 1000
    adversarial_epochs: int = 200
    adversarial_lr: float = 2e-4


@dataclass(frozen=True)
class Profile:
    """One named set of training configurations, one per stage."""

    name: str
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    gan: GanConfig = field(default_factory=GanConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)


PROFILES: dict[str, Profile] = {
    "paper": Profile(
        "paper",
        controller=ControllerConfig(epochs=750, batch_size=256, lr=7e-4),
        gan=GanConfig(epochs=750, batch_size=256, lr=7e-4, g_channels=512, d_width=64),
        distill=DistillConfig(steps=60000, cache_size=1_000_000, adversarial_epochs=750),
    ),
    # Shared 2-core CPU: the discriminator is most of a GAN step's cost (a narrow one: d_width 8).
    "cpu": Profile(
        "cpu",
        controller=ControllerConfig(epochs=300, batch_size=128, lr=1e-3),
        gan=GanConfig(
            epochs=10,
            batch_size=64,
            lr=0.0,
            d_lr=7e-4,
            g_channels=128,
            d_width=8,
            grid_every=5,
            pretrain_epochs=40,
            pretrain_lr=7e-4,
        ),
        distill=DistillConfig(
            steps=6000, batch_size=256, cache_size=200_000, checkpoint_every=500, adversarial_epochs=30
        ),
    ),
    "smoke": Profile(
        "smoke",
        controller=ControllerConfig(epochs=3, batch_size=32, lr=3e-3, hidden=(8, 8, 8)),
        gan=GanConfig(epochs=2, batch_size=16, lr=7e-4, g_channels=32, d_width=4, grid_every=1),
        distill=DistillConfig(
            hidden=(16, 16),
            steps=20,
            batch_size=16,
            cache_size=256,
            checkpoint_every=10,
            adversarial_epochs=2,
        ),
    ),
}


def get_profile(name: str, **overrides) -> Profile:
    """The profile called ``name``; ``overrides`` replace whole stage configs (``gan=GanConfig(...)``)."""
    if name not in PROFILES:
        raise InputError(f"unknown training profile {name!r}; choose one of {', '.join(PROFILES)}")
    return replace(PROFILES[name], **overrides)
