"""Certified distance from each image to the generator's images: min over the latent box of ‖G(z, s) − o‖₂.

For an image ``o`` (``m`` pixels, [0, 1] convention) taken at state ``s``, the recall question of the paper
(Section V) is how close the generator comes to it with the state held at ``s``:

    d(o, s) = min_{z ∈ latent box, s' ∈ [s − r, s + r]} ‖G(z, s') − o‖₂     (r = ``state_radius``, often 0)

`certified_distance` brackets ``d`` by branch and bound over the latent box, many images at once:

* upper bound: ``‖G(z̄, s) − o‖₂`` at concrete latent points z̄ (one per sub-box), so it is a distance attained;
* lower bound per sub-box: the distance from ``o`` to the enclosure ``{y : A_l x + b_l ≤ y ≤ A_u x + b_u, x in
  the sub-box}`` of the generator's outputs given by sound linear bounds. That is a small convex problem,
  ``min_x f(x)``, ``f(x) = Σ_i max(0, A_l,i x + b_l,i − o_i, o_i − A_u,i x − b_u,i)²``. A few projected Newton
  steps find a point x̄; the bound itself never uses f(x̄): it is the Lagrangian minorant
  ``f(x) ≥ Σ_i 2 t_i ℓ_i(x) − t_i²`` (valid for any t_i ≥ 0 and any affine piece ℓ_i of pixel i, because
  h² ≥ 2 t h − t² and h ≥ ℓ), minimised exactly over the box, with t_i and ℓ_i taken at x̄. Any x̄ gives a sound
  bound; a good x̄ makes it tight. The distance to the interval box ``max(0, l − o, o − u)`` is computed beside
  it and the larger of the two kept. Both carry an explicit float64 rounding margin.
* with ``projection=True`` (the default) also the projection bound ``‖G(x) − o‖ ≥ u·(G(x) − o)`` for the
  unit u along G(x̄) − o, with max over the box of −u·G(x) from CROWN: tighter per box, dearer per box.

The search is `maximize`'s branch and bound (`verigan.optimize.bab.BranchAndBound`) on minus the distance,
with a `Search` (`RECALL_SEARCH`): sub-boxes within ``tol`` of the image's upper bound are no longer split (their
lower bounds still count); an image stops when ``upper − lower ≤ tol`` (then ``converged``) or when its
``max_splits`` are spent. ``converged`` is true exactly when the reported gap is at most ``tol``.

`sampled_distance` is the paper's approximate method beside it: the minimum over a dense grid (or random
samples) of latent points. It is an upper bound of ``d`` and never below the certified lower bound.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from verigan._errors import InputError
from verigan._parallel import in_processes, one_blas_thread, spans
from verigan._typing import Array, BoolArray, IntArray
from verigan.bounds.base import similar_sizes
from verigan.networks.network import Network
from verigan.optimize.bab import BranchAndBound, OptimizeResult, Pool
from verigan.optimize.search import Search, search_of

_EPS = np.finfo(np.float64).eps
BOXES_PER_CALL = 32
"""Sub-boxes per bound call, sorted by size: small calls of similar boxes measured fastest (bench/README.md)."""
_UPPER_SLACK = 1e-10
"""Relative and absolute slack added to evaluated distances, covering the float64 evaluation error of G."""


@dataclass(frozen=True)
class Distances:
    """Certified brackets ``lower ≤ d(o_i, s_i) ≤ upper`` for N images.

    Attributes:
        lower, upper: ``(N,)`` distances in pixel units of the [0, 1] image convention (ℓ2 over all pixels).
        z_best: ``(N, n_latent)`` latent points whose generated image is at distance ≤ ``upper``.
        converged: ``(N,)`` exactly ``upper − lower ≤ tol``.
        splits: ``(N,)`` sub-box splits spent per image.
        tol: the gap asked for.
    """

    lower: Array
    upper: Array
    z_best: Array
    converged: BoolArray
    splits: IntArray
    tol: float


@dataclass(frozen=True, eq=False)
class RecallResult:
    """What the recall stage gives: a held-out set's certified and sampled distances to the generator.

    Attributes:
        distances: the certified `Distances` of the held-out images.
        sampled: ``(N,)`` sampled distances (upper bounds of the true minimum).
        images: ``(N, 8, 16)`` the held-out images; states: ``(N, 3)`` theirs.
        generated: ``(N, 8, 16)`` G(z_best, s), the attained points of the certified upper bounds.
        key: the store key of the distances.
    """

    distances: Distances
    sampled: Array
    images: Array
    states: Array
    generated: Array
    key: str


@dataclass(frozen=True)
class SampledDistances:
    """The sampling (approximate) distance: ``distance[i] = min_k ‖G(z_k, s_i) − o_i‖₂`` over the samples.

    Attributes:
        distance: ``(N,)``; an upper bound of the true minimum (it is attained at ``z_best``).
        z_best: ``(N, n_latent)``.
        samples: how many latent points each image saw.
    """

    distance: Array
    z_best: Array
    samples: int


def latent_box(bound: float, n_latent: int = 2) -> tuple[Array, Array]:
    """The latent box ``[−bound, bound]^n_latent`` (the paper verifies on 0.8), as ``(lower, upper)``."""
    if not (np.isfinite(bound) and bound > 0):
        raise InputError(f"`latent_bound` must be a positive number, got {bound!r}")
    return np.full(n_latent, -float(bound)), np.full(n_latent, float(bound))


def _check(generator: Network, images, states, latent_lower, latent_upper):
    images = np.asarray(images, dtype=np.float64)
    if images.size == 0:
        raise InputError("no images given")
    images = images.reshape(images.shape[0], -1) if images.ndim > 1 else images.reshape(1, -1)
    states = np.atleast_2d(np.asarray(states, dtype=np.float64))
    lo = np.asarray(latent_lower, dtype=np.float64).reshape(-1)
    hi = np.asarray(latent_upper, dtype=np.float64).reshape(-1)
    if lo.shape != hi.shape or np.any(lo > hi):
        raise InputError("the latent box needs `latent_lower` ≤ `latent_upper`, of one length")
    if images.shape[1] != generator.n_outputs:
        raise InputError(f"images have {images.shape[1]} pixels, the generator outputs {generator.n_outputs}")
    if states.shape[0] != images.shape[0]:
        raise InputError(f"{images.shape[0]} images but {states.shape[0]} states")
    if lo.size + states.shape[1] != generator.n_inputs:
        raise InputError(
            f"the generator takes {generator.n_inputs} inputs, but the latent box has {lo.size} and the "
            f"states {states.shape[1]} columns"
        )
    if not (np.isfinite(images).all() and np.isfinite(states).all()):
        raise InputError("images or states contain NaN or infinite values")
    return images, states, lo, hi


def _distance(generator: Network, x: Array, targets: Array) -> Array:
    """``‖G(x_k) − o_k‖₂`` with the evaluation slack, ``x`` (K, n), ``targets`` (K, m) -> (K,)."""
    d = np.sqrt(np.sum((generator.evaluate(x) - targets) ** 2, axis=-1))
    return d * (1 + _UPPER_SLACK) + _UPPER_SLACK


def sampled_distance(
    generator: Network,
    images,
    states,
    *,
    latent_lower,
    latent_upper,
    samples: int = 1024,
    seed: int | None = None,
    chunk_rows: int = 1 << 16,
) -> SampledDistances:
    """The paper's approximate distance: minimum over latent samples of ``‖G(z, s_i) − o_i‖₂``.

    Arguments:
        generator: ``(z, s) -> image``, ``n_latent + n_state`` inputs, ``m`` outputs in the images' units.
        images: ``(N, m)`` or ``(N, 8, 16)``; states: ``(N, n_state)`` physical (p in m, θ in degrees).
        latent_lower, latent_upper: ``(n_latent,)`` the latent box.
        samples: latent points per image. With ``seed=None`` a regular grid of ``⌈samples^(1/n_latent)⌉``
            points per axis, corners included (the same grid for every image); otherwise uniform random
            points from ``np.random.default_rng(seed)``, fresh for each image.
        chunk_rows: generator evaluations per batch (memory).

    Returns:
        `SampledDistances`, an upper bound of the certified distance, vectorised over images.
    """
    images, states, lo, hi = _check(generator, images, states, latent_lower, latent_upper)
    if samples < 1:
        raise InputError(f"`samples` must be at least 1, got {samples}")
    n_latent, n = lo.size, images.shape[0]
    rng = None if seed is None else np.random.default_rng(seed)
    if rng is None:
        per_axis = max(1, int(np.ceil(samples ** (1.0 / n_latent) - 1e-9)))
        axes = [
            np.linspace(a, b, per_axis) if per_axis > 1 else np.array([(a + b) / 2])
            for a, b in zip(lo, hi, strict=True)
        ]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_latent)
    count = per_axis**n_latent if rng is None else samples
    distance = np.empty(n)
    z_best = np.empty((n, n_latent))
    per_chunk = max(1, chunk_rows // count)
    for start in range(0, n, per_chunk):
        stop = min(n, start + per_chunk)
        k = stop - start
        z = np.broadcast_to(grid, (k, count, n_latent)) if rng is None else rng.uniform(lo, hi, (k, count, n_latent))
        s = np.broadcast_to(states[start:stop, None, :], (k, count, states.shape[1]))
        x = np.concatenate([z, s], axis=-1).reshape(k * count, -1)
        target = np.repeat(images[start:stop], count, axis=0)
        d = _distance(generator, x, target).reshape(k, count)
        best = np.argmin(d, axis=1)
        distance[start:stop] = d[np.arange(k), best]
        z_best[start:stop] = z[np.arange(k), best]
    return SampledDistances(distance=distance, z_best=z_best, samples=int(count))


def _default_bounds(generator: Network, linear_bounds, objective_upper, projection: bool, alpha_steps: int):
    """The enclosure and projection bound functions; by default one DeepZ pass per batch serves both.

    The boxes handed to them are already inside the generator's domain (`certified_distance` restricts the
    whole boxes once), so the pass runs on the fused layers directly.
    """
    from verigan.bounds import Layers
    from verigan.bounds.linear import Enclosure
    from verigan.bounds.zonotope import propagate_zonotope

    layers = Layers.of(generator)
    last: list = []  # the current batch's pass, so that the projection bound reuses the enclosure's

    def shared(lo, hi):
        if not (last and last[0] is lo and last[1] is hi):
            last[:] = [lo, hi, Enclosure(layers, lo, hi, propagate_zonotope(layers, lo, hi))]
        return last[2]

    enclose = linear_bounds or (lambda lo, hi: shared(lo, hi).linear_bounds())
    if objective_upper is None and projection:
        objective_upper = lambda lo, hi, c: shared(lo, hi).objective_bound(c, alpha_steps=alpha_steps)  # noqa: E731
    return enclose, objective_upper


RECALL_SEARCH = Search(tol=1e-3, max_splits=500, branching="widest", alpha_steps=0, batch_size=1024)
"""`certified_distance`'s default search: ``tol`` is the target gap ``upper − lower`` per image, ``max_splits``
its budget of sub-box splits (an image that spends it is reported unconverged); ``branching`` must be
``"widest"`` (the widest latent input); ``alpha_steps`` are the projection bound's (CROWN's adaptive slopes:
optimising them saves a few splits here at a higher cost per box, bench/README.md); ``splits_per_round``
sub-boxes are split per image and round (best first), at most ``batch_size // 2`` in all (bounded in
size-sorted calls of `BOXES_PER_CALL`); ``max_active`` images are searched at once (the next start as they
settle)."""


@one_blas_thread()
def certified_distance(
    generator: Network,
    images,
    states,
    search: Search | None = None,
    *,
    latent_lower,
    latent_upper,
    state_radius: float = 0.0,
    initial_grid: int = 2,
    newton_steps: int = 4,
    linear_bounds: Callable | None = None,
    objective_upper: Callable | None = None,
    projection: bool = True,
    progress: Callable[[int, int], None] | None = None,
    chunk: int | None = None,
    workers: int = 1,
    **overrides: Any,
) -> Distances:
    """Certified ``[lower, upper]`` of ``min_{z ∈ latent box} ‖G(z, s_i) − o_i‖₂`` per image, batched B&B.

    Arguments:
        generator: ``(z, s) -> image`` (``n_latent + n_state`` inputs, ``m`` outputs, as the images).
        images: ``(N, m)`` or ``(N, 8, 16)``; states: ``(N, n_state)`` physical units.
        search: the branch and bound (default `RECALL_SEARCH`, which says what each field does here;
            ``overrides`` change single fields of it).
        latent_lower, latent_upper: ``(n_latent,)`` the latent box (see `latent_box`).
        state_radius: half-width of the state box around each ``s_i`` (0: the state is fixed; the paper 1e-5).
        initial_grid: each image's latent box starts cut into ``initial_grid^n_latent`` sub-boxes.
        newton_steps: projected Newton steps per sub-box (quality of x̄, never soundness).
        linear_bounds: ``(lower, upper) -> (A_lower, b_lower, A_upper, b_upper)`` sound affine bounds of G on
            boxes ``(B, n)``; default `verigan.bounds.linear_bounds` of the generator.
        objective_upper: ``(lower, upper, c (B, m)) -> (B,)``, a sound upper bound of max over each box of
            ``c·G(x)``, for the projection bound (used when given).
        projection: add the projection bound with `verigan.bounds.objective_upper` (CROWN backward). It
            doubles the cost per sub-box and more than halves the splits (published generator, renders).
        progress: called as ``progress(settled, N)`` as images settle (each chunk, with ``chunk``).
        chunk: images per independent search (default: all in one). Results depend on the chunking, never on
            ``workers``.
        workers: processes working on the chunks (each with one BLAS thread; needs the default bound
            functions, and ``chunk`` defaults to 250 with more than one).

    Returns:
        `Distances`. Why sound: every sub-box's lower bound is a float64-safe lower bound of f over the box
        (module docstring), every upper bound is attained at a concrete latent point, and a box is dropped
        only when its lower bound is within tol of the image's upper bound, and then its lower bound is kept.
    """
    search = search_of(search or RECALL_SEARCH, overrides)
    if search.branching != "widest":
        raise InputError(
            f'recall bisects the widest latent input: search.branching {search.branching!r} must be "widest"'
        )
    images, states, lat_lo, lat_hi = _check(generator, images, states, latent_lower, latent_upper)
    if workers < 1 or (chunk is not None and chunk < 1):
        raise InputError("`workers` and `chunk` must be at least 1")
    if workers > 1 or (chunk is not None and chunk < images.shape[0]):
        if workers > 1 and (linear_bounds is not None or objective_upper is not None):
            raise InputError("`workers` > 1 needs the default bound functions (custom ones cannot be sent)")
        options = dict(
            latent_lower=lat_lo,
            latent_upper=lat_hi,
            state_radius=state_radius,
            initial_grid=initial_grid,
            newton_steps=newton_steps,
            linear_bounds=linear_bounds,
            objective_upper=objective_upper,
            projection=projection,
        )
        return _in_chunks(generator, images, states, search, options, chunk or 250, workers, progress)
    if initial_grid < 1:
        raise InputError(f"`initial_grid` must be at least 1, got {initial_grid!r}")
    if not (state_radius >= 0 and np.isfinite(state_radius)):
        raise InputError(f"`state_radius` must be ≥ 0, got {state_radius!r}")
    enclose, project = _default_bounds(generator, linear_bounds, objective_upper, projection, search.alpha_steps)
    n_img, n_lat = images.shape[0], lat_lo.size
    # Whole boxes (latent × state), restricted to the generator's domain (where its clip is the identity).
    full_lo = np.concatenate([np.broadcast_to(lat_lo, (n_img, n_lat)), states - state_radius], axis=1)
    full_hi = np.concatenate([np.broadcast_to(lat_hi, (n_img, n_lat)), states + state_radius], axis=1)
    full_lo, full_hi = generator.restrict_box(full_lo, full_hi)
    bounds = partial(_box_lower_bounds, enclose, project, generator, n_lat=n_lat, newton_steps=newton_steps)
    state = _Distance(search, bounds, images, states, full_lo, full_hi, n_lat, initial_grid)
    settled = [0]

    def say(group: OptimizeResult) -> None:
        settled[0] += group.index.size
        if progress is not None:
            progress(settled[0], n_img)

    r = state.run(say)
    lower, upper = -r.bound, -r.value
    return Distances(lower, upper, r.point, r.converged, r.n_splits, float(search.tol))


class _Distance(BranchAndBound):
    """`certified_distance` as the shared branch and bound: it maximises minus the distance, so a sub-box's
    upper bound is minus its lower bound on the distance and the distances attained at x̄ raise the best
    values. Pruning within tol and keeping the pruned bounds reports what dropping only the sub-boxes whose lower
    bound reaches the upper bound does: a sub-box within tol of it is never split again (the upper bound only
    falls), so it counts in the lower bound just as a kept one does. The latent box starts cut into a grid;
    each sub-box is bisected along its widest latent input."""

    def __init__(self, search: Search, bounds, images, states, full_lo, full_hi, n_lat: int, initial_grid: int):
        super().__init__(search, full_lo.shape[1], (full_lo[:, :n_lat] + full_hi[:, :n_lat]) / 2)
        self.cap = search.batch_size // 2
        self.bounds, self.images, self.states = bounds, images, states
        self.full_lo, self.full_hi, self.n_lat, self.initial_grid = full_lo, full_hi, n_lat, initial_grid

    def roots(self, problems: IntArray) -> Pool:
        """A grid of ``initial_grid^n_latent`` sub-boxes over each image's latent box."""
        n_lat, grid, full_lo, full_hi = self.n_lat, self.initial_grid, self.full_lo, self.full_hi
        edges = np.linspace(0.0, 1.0, grid + 1)
        cells = np.stack(np.meshgrid(*[np.arange(grid)] * n_lat, indexing="ij"), axis=-1).reshape(-1, n_lat)
        width = full_hi - full_lo
        owner = np.repeat(problems, len(cells))
        lo, hi = full_lo[owner].copy(), full_hi[owner].copy()
        tiles = np.tile(cells, (problems.size, 1))
        lo[:, :n_lat] = full_lo[owner, :n_lat] + edges[tiles] * width[owner, :n_lat]
        hi[:, :n_lat] = full_lo[owner, :n_lat] + edges[tiles + 1] * width[owner, :n_lat]
        hi[:, :n_lat] = np.where(tiles + 1 == grid, full_hi[owner, :n_lat], hi[:, :n_lat])
        return self.bound(lo, hi, owner)

    def children(self, parents: Pool, lo: Array, hi: Array) -> Pool:
        return self.bound(lo, hi, np.concatenate([parents.owner, parents.owner]))

    def bound(self, lo: Array, hi: Array, owner: IntArray) -> Pool:
        """Minus the lower bounds of the boxes; the distances their x̄ attain raise the best values.

        Boxes are bounded in chunks of similar size: a chunk costs as much as its box with the most unstable
        neurons.
        """
        n_lat = self.n_lat
        ub = np.empty(len(owner))
        for sl in similar_sizes(lo[:, :n_lat], hi[:, :n_lat], BOXES_PER_CALL):
            lb, xbar, d = self.bounds(lo[sl], hi[sl], self.images[owner[sl]], self.states[owner[sl]])
            ub[sl] = -lb
            self.attain(owner[sl], -d, xbar[:, :n_lat])
        score = np.concatenate([hi[:, :n_lat] - lo[:, :n_lat], np.full((len(owner), lo.shape[1] - n_lat), -1.0)], 1)
        return Pool(lo, hi, ub, score, owner)


def _chunk_job(args) -> Distances:
    generator, images, states, search, options = args
    return certified_distance(generator, images, states, search, **options)


def _in_chunks(generator, images, states, search, options, chunk, workers, progress) -> Distances:
    """`certified_distance` on chunks of ``chunk`` images, in order or in ``workers`` spawned processes."""
    n = images.shape[0]
    chunks = spans(n, chunk)
    jobs = [(generator, images[sp], states[sp], search, options) for sp in chunks]
    say = progress or (lambda done, total: None)
    parts: dict[int, Distances] = {}
    for k, part in in_processes(_chunk_job, jobs, workers):
        parts[k] = part
        say(sum(chunks[j].stop - chunks[j].start for j in parts), n)
    ordered = [parts[k] for k in range(len(chunks))]
    return Distances(
        lower=np.concatenate([d.lower for d in ordered]),
        upper=np.concatenate([d.upper for d in ordered]),
        z_best=np.concatenate([d.z_best for d in ordered]),
        converged=np.concatenate([d.converged for d in ordered]),
        splits=np.concatenate([d.splits for d in ordered]),
        tol=ordered[0].tol,
    )


def _concretise(a: Array, b: Array, c: Array, r: Array, sign: float) -> Array:
    """Sound ``min`` (sign −1) or ``max`` (sign +1) over the box ``c ± r`` of ``a x + b``; a (B,m,n)."""
    mid = np.einsum("bmn,bn->bm", a, c) + b
    spread = np.abs(a) @ r[:, :, None]
    spread = spread[..., 0]
    n = a.shape[-1]
    margin = 2 * (n + 4) * _EPS * (np.abs(a) @ (np.abs(c) + r)[:, :, None])[..., 0] + 2 * (n + 4) * _EPS * np.abs(b)
    return mid + sign * (spread + margin)


def _pieces(a_l, b_l, a_u, b_u, o, x):
    """Per pixel: the lower piece ``a_l x + b_l − o`` and the upper piece ``o − a_u x − b_u``."""
    below = np.einsum("b...mn,b...n->b...m", a_l, x) + b_l - o
    above = o - np.einsum("b...mn,b...n->b...m", a_u, x) - b_u
    return below, above


def _box_lower_bounds(enclose, project, generator, lo, hi, targets, states, *, n_lat, newton_steps):
    """Sound lower bounds of min over each box of ‖G(x) − o‖₂, the point x̄ found and ‖G(x̄) − o‖₂ (+ slack).

    Arguments: ``enclose(lo, hi)`` -> linear bounds (A_lower, b_lower, A_upper, b_upper),
    ``project(lo, hi, c)`` (or None) -> sound upper bound ``(B,)`` of max over the box of ``c·G(x)``;
    boxes ``lo, hi`` (B, n), ``targets`` (B, m), ``states`` (B, n_state) the images' own states (where x̄ is
    evaluated).
    """
    bounds = enclose(lo, hi)
    a_l = np.asarray(bounds.A_lower, dtype=np.float64)
    b_l = np.asarray(bounds.b_lower, dtype=np.float64)
    a_u = np.asarray(bounds.A_upper, dtype=np.float64)
    b_u = np.asarray(bounds.b_upper, dtype=np.float64)
    m, n = targets.shape[1], lo.shape[1]
    c = np.clip((lo + hi) / 2, lo, hi)
    r = np.maximum(np.maximum(hi - c, c - lo), 0.0) * (1 + 4 * _EPS)  # c ± r contains [lo, hi] despite rounding

    # Interval box: d_i = max(0, l_i − o_i, o_i − u_i), l and u outward-rounded.
    l_box = _concretise(a_l, b_l, c, r, -1.0)
    u_box = _concretise(a_u, b_u, c, r, +1.0)
    gap = np.maximum(np.maximum(l_box - targets, targets - u_box), 0.0)
    gap = np.maximum(gap - 2 * _EPS * (np.abs(l_box) + np.abs(u_box) + np.abs(targets)), 0.0)
    lb_sq = np.sum(gap**2, axis=1) * (1 - 2 * (m + 4) * _EPS)

    # Linear enclosure: x̄ by projected Newton over the latent coordinates, then the Lagrangian minorant.
    xbar = _newton(a_l, b_l, a_u, b_u, targets, c, lo, hi, n_lat, newton_steps)
    below, above = _pieces(a_l, b_l, a_u, b_u, targets, xbar)
    t = np.maximum(np.maximum(below, above), 0.0)
    use_lower = below >= above
    alpha = np.where(use_lower[..., None], a_l, -a_u)  # (B, m, n): ℓ_i(x) = α_i x + κ_i
    kappa = np.where(use_lower, b_l - targets, targets - b_u)
    w = 2 * np.einsum("bm,bmn->bn", t, alpha)
    value = np.sum(2 * t * kappa - t**2, axis=1) + np.sum(w * c - np.abs(w) * r, axis=1)
    size = np.abs(c) + r
    magnitude = (
        np.sum(
            2 * t * (np.einsum("bmn,bn->bm", np.abs(alpha), size) + np.abs(np.where(use_lower, b_l, b_u)))
            + 2 * t * np.abs(targets),
            axis=1,
        )
        + np.sum(t**2, axis=1)
        + np.sum(np.abs(w) * size, axis=1)
    )
    lb_sq = np.maximum(lb_sq, value - 2 * (m + n + 8) * _EPS * magnitude)

    # G(x̄) is concrete: its distance is an upper bound attained. With ``project``, also the projection bound
    # ‖G(x) − o‖ ≥ u·(G(x) − o) for any unit u (Cauchy–Schwarz), u along G(x̄) − o, max over the box of
    # −u·G(x) bounded soundly (e.g. CROWN's backward pass).
    lam = generator.evaluate(np.concatenate([xbar[:, :n_lat], states], axis=1)) - targets
    norm = np.sqrt(np.sum(lam**2, axis=1))
    if project is not None:
        u = lam / np.where(norm > 0, norm, 1.0)[:, None]
        top = np.asarray(project(lo, hi, -u), dtype=np.float64)  # ≥ max over the box of −u·G(x)
        value = -top - np.sum(u * targets, axis=1)
        value = value - 2 * (m + 8) * _EPS * (np.abs(top) + np.sum(np.abs(u * targets), axis=1))
        lb_sq = np.maximum(lb_sq, np.where(value > 0, value, 0.0) ** 2 * (1 - 4 * _EPS))

    lb_sq = np.maximum(lb_sq, 0.0)
    return np.sqrt(lb_sq) * (1 - 2 * _EPS), xbar, norm * (1 + _UPPER_SLACK) + _UPPER_SLACK


def _objective(a_l, b_l, a_u, b_u, o, x):
    below, above = _pieces(a_l, b_l, a_u, b_u, o, x)
    return np.sum(np.maximum(np.maximum(below, above), 0.0) ** 2, axis=-1)


_STEPS = np.array([1.0, 0.5, 0.25, 0.05])


def _newton(a_l, b_l, a_u, b_u, o, x, lo, hi, n_lat, steps):
    """Projected Newton on f over the latent coordinates of each box (state coordinates held at the centre).

    f is convex and piecewise quadratic; its Gauss–Newton Hessian on the active pieces is exact on each piece.
    Coordinates at a bound with the gradient pushing outward are held (Bertsekas' projected Newton). Each step
    tries a few step lengths and keeps the best point, so f never increases. Only x̄'s quality depends on this.
    """
    x = x.copy()
    bsz = x.shape[0]
    f = _objective(a_l, b_l, a_u, b_u, o, x)
    lat_lo, lat_hi = lo[:, :n_lat], hi[:, :n_lat]
    width = np.maximum(lat_hi - lat_lo, 0.0)
    eye = np.eye(n_lat)
    for _ in range(steps):
        below, above = _pieces(a_l, b_l, a_u, b_u, o, x)
        h = np.maximum(np.maximum(below, above), 0.0)
        use_lower = below >= above
        alpha = np.where(use_lower[..., None], a_l[..., :n_lat], -a_u[..., :n_lat]) * (h > 0)[..., None]
        g = 2 * np.einsum("bm,bmn->bn", h, alpha)
        hess = 2 * np.einsum("bmi,bmj->bij", alpha, alpha)
        z = x[:, :n_lat]
        at_lo = (z <= lat_lo + 1e-12 * width) & (g > 0)
        at_hi = (z >= lat_hi - 1e-12 * width) & (g < 0)
        free = ~(at_lo | at_hi)
        both = free[:, :, None] & free[:, None, :]
        trace = np.trace(hess, axis1=1, axis2=2)
        ridge = 1e-9 * trace + 1e-12
        hf = np.where(both, hess, 0.0) + eye * np.where(free, ridge[:, None], 1.0)[:, None, :]
        gf = np.where(free, g, 0.0)
        d = -np.linalg.solve(hf, gf[..., None])[..., 0]
        cand = z[:, None, :] + _STEPS[None, :, None] * d[:, None, :]
        grad_step = z - g / (trace[:, None] + 1e-12)
        cand = np.concatenate([cand, grad_step[:, None, :]], axis=1)
        cand = np.clip(cand, lat_lo[:, None, :], lat_hi[:, None, :])
        full = np.broadcast_to(x[:, None, :], (bsz, cand.shape[1], x.shape[1])).copy()
        full[..., :n_lat] = cand
        fc = _objective(a_l[:, None], b_l[:, None], a_u[:, None], b_u[:, None], o[:, None], full)
        k = np.argmin(fc, axis=1)
        better = fc[np.arange(bsz), k] < f
        x[better] = full[np.arange(bsz), k][better]
        f = np.where(better, fc[np.arange(bsz), k], f)
    return x
