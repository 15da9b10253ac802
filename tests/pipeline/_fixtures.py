"""Tiny stand-in problems for the pipeline tests: random NNet networks and a TOML file in a folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests._nets import random_network
from verigan.networks.nnet import save_nnet


def write_networks(folder: Path, seed: int = 0) -> tuple[Path, Path]:
    """A random generator (z1, z2, p, θ) -> 128 pixels in about [-1, 1] and a controller 128 -> (p̂, θ̂)."""
    rng = np.random.default_rng(seed)
    g = random_network(rng, [4, 8, 128], scale=0.3)
    c = random_network(rng, [128, 6, 2], scale=0.5)
    folder.mkdir(parents=True, exist_ok=True)
    save_nnet(g, folder / "gen.nnet")
    save_nnet(c, folder / "ctrl.nnet")
    return folder / "gen.nnet", folder / "ctrl.nnet"


TINY = {"tol": 0.01, "max_splits": 4, "chunk_size": 4, "recall_images": 0, "simulate": False}


def write_problem(folder: Path, extra: str = "", *, grid=(4, 4), **settings) -> Path:
    """A TOML taxi problem over the stand-in networks with tiny budgets (`TINY`, updated by ``settings``);
    ``extra`` is added at the top."""
    write_networks(folder)
    values = {**TINY, **settings}
    lines = "\n".join(f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v)}" for k, v in values.items())
    text = f"""
name = "tiny"
generator = "gen.nnet"
controller = "ctrl.nnet"
{extra}

[state]
grid = [{grid[0]}, {grid[1]}]

[settings]
{lines}
"""
    path = folder / "problem.toml"
    path.write_text(text)
    return path
