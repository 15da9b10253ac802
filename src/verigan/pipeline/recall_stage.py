"""The recall stage: certified and sampled distances of a rendered held-out set to the generator, stored in
chunks of images."""

from __future__ import annotations

import numpy as np

from verigan._errors import ProblemError
from verigan._parallel import spans as chunk_spans
from verigan.networks.network import Network
from verigan.pipeline.problem import Problem
from verigan.pipeline.store import STORE_VERSION, Progress, Store, key_of, no_progress
from verigan.recall.distance import RECALL_SEARCH, Distances, RecallResult


def held_out_set(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Rendered held-out images (N, 8, 16) in [0, 1] and their states (N, 3), seeded by settings.seed."""
    from verigan.observations.datasets import sample_states
    from verigan.observations.render import render

    s = problem.settings
    states = sample_states(
        s.recall_images,
        seed=np.random.default_rng([s.seed, 1]),
        p=(problem.state_lower[0], problem.state_upper[0]),
        theta=(problem.state_lower[1], problem.state_upper[1]),
    )
    images = render(states, seed=np.random.default_rng([s.seed, 2]))
    return np.asarray(images, dtype=np.float64), states


def compute_recall(
    problem: Problem, generator: Network, store: Store, progress: Progress = no_progress
) -> RecallResult:
    """Certified and sampled distances of the held-out set to the generator, in stored chunks of images."""
    from verigan.recall import certified_distance, latent_box, sampled_distance

    s = problem.settings
    images, states = held_out_set(problem)
    if generator.n_outputs != images[0].size:
        raise ProblemError(
            f"{problem.source}: generator gives {generator.n_outputs} pixels; rendered images have {images[0].size}"
        )
    lo, hi = latent_box(problem.latent_bound)
    weights = [a for layer in zip(generator.weights, generator.biases, strict=True) for a in layer]
    key = key_of(
        {
            "stage": "recall",
            "version": STORE_VERSION,
            **s.recall_search.key_fields(RECALL_SEARCH, always=("tol", "max_splits")),
            "chunk": s.recall_chunk,
            "latent_bound": problem.latent_bound,
        },
        images,
        states,
        *weights,
        *[np.asarray(x, dtype=np.float64) for x in (generator.input_offset, generator.input_scale) if x is not None],
    )
    store.open(key, {"stage": "recall", "images": len(images)})
    n = len(images)
    spans = list(enumerate(chunk_spans(n, s.recall_chunk)))
    done = store.chunks(key)
    progress("recall", sum(sl.stop - sl.start for i, sl in spans if i in done), n)
    for i, sl in spans:
        if i in done:
            continue
        r = certified_distance(
            generator,
            images[sl],
            states[sl, :2],
            s.recall_search,
            latent_lower=lo,
            latent_upper=hi,
        )
        sampled = sampled_distance(generator, images[sl], states[sl, :2], latent_lower=lo, latent_upper=hi)
        done[i] = {
            "lower": r.lower,
            "upper": r.upper,
            "z_best": r.z_best,
            "converged": r.converged,
            "splits": r.splits,
            "sampled": sampled.distance,
        }
        store.put(key, i, done[i])
        progress("recall", sl.stop, n)
    a = {k: np.concatenate([done[i][k] for i, _ in spans]) for k in done[spans[0][0]]} if spans else {}
    generated = generator.evaluate(np.c_[a["z_best"], states[:, :2]]).reshape(images.shape)
    d = Distances(a["lower"], a["upper"], a["z_best"], a["converged"], a["splits"], s.recall_search.tol)
    return RecallResult(d, a["sampled"], images, states, generated, key)
