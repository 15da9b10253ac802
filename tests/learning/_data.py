"""Synthetic runway-like training data for the learning tests: a bright centreline that moves with (p, θ)."""

from __future__ import annotations

import numpy as np

from verigan.learning import TrainingData


def synthetic(n: int, seed: int) -> TrainingData:
    """``n`` states (p m, θ deg, downtrack m) and (n, 8, 16) images in [0, 1] that depend on them smoothly."""
    rng = np.random.default_rng(seed)
    p, theta = rng.uniform(-11, 11, n), rng.uniform(-30, 30, n)
    downtrack = rng.uniform(322, 522, n)
    rows, cols = np.arange(8)[None, :, None], np.arange(16)[None, None, :]
    centre = 7.5 + 0.5 * p[:, None, None] + 0.1 * (rows - 4) * theta[:, None, None]
    images = 0.3 + 0.6 * np.exp(-((cols - centre) ** 2) / 4.0) + 0.05 * np.sin(downtrack)[:, None, None]
    images = np.clip(images + rng.normal(0, 0.02, images.shape), 0, 1).astype(np.float32)
    return TrainingData(np.stack([p, theta, downtrack], axis=1), images)


def write_h5(path, data: TrainingData) -> None:
    """Write ``data`` in the VerifyGAN layout (X_train states, y_train images)."""
    import h5py

    with h5py.File(path, "w") as f:
        f["X_train"] = data.states
        f["y_train"] = data.images
