"""Certified distances: sound (never above a sampled distance), honest flags, exact on an affine generator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from tests._nets import random_network
from verigan._errors import InputError
from verigan.bounds import Interval, output_bounds
from verigan.networks import Network
from verigan.optimize import Search, maximize
from verigan.optimize.bab import BranchAndBound
from verigan.recall.distance import RECALL_SEARCH, certified_distance, latent_box, sampled_distance

LOW, HIGH = latent_box(0.8)


def _problem(rng, n_images=6, sizes=(4, 12, 12, 10), noise=0.2):
    g = random_network(rng, sizes)
    states = np.c_[rng.uniform(-1, 1, n_images), rng.uniform(-1, 1, n_images)]
    z = rng.uniform(-1.2, 1.2, (n_images, 2))  # some optima on the latent box's faces
    images = g.evaluate(np.c_[z, states]) + rng.normal(0, noise, (n_images, g.n_outputs))
    return g, images, states


def _dense(g, images, states, n=121):
    axis = np.linspace(-0.8, 0.8, n)
    zz = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    out = []
    for o, s in zip(images, states, strict=True):
        y = g.evaluate(np.c_[zz, np.broadcast_to(s, (len(zz), 2))])
        out.append(np.sqrt(((y - o) ** 2).sum(axis=1)).min())
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lower_bound_below_every_sampled_distance(seed):
    rng = np.random.default_rng(seed)
    g, images, states = _problem(rng)
    d = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, tol=1e-3, max_splits=300)
    dense = _dense(g, images, states)
    rand = sampled_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, samples=3000, seed=seed)
    assert np.all(d.lower <= d.upper)
    assert np.all(d.lower <= dense)
    assert np.all(d.lower <= rand.distance)
    # the upper bound is attained: a concrete latent point in the box at that distance
    assert np.all((d.z_best >= LOW) & (d.z_best <= HIGH))
    attained = np.sqrt(((g.evaluate(np.c_[d.z_best, states]) - images) ** 2).sum(axis=1))
    assert np.all(attained <= d.upper)
    assert d.converged.all(), (d.upper - d.lower, d.splits)
    # converged with gap ≤ tol, so the dense grid cannot beat the upper bound by more than tol
    assert np.all(dense >= d.upper - 1e-3 - 1e-9)


def test_converged_flag_is_honest(rng):
    g, images, states = _problem(rng, n_images=8, noise=0.5)
    for splits in (0, 3, 400):
        d = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, max_splits=splits)
        np.testing.assert_array_equal(d.converged, d.upper - d.lower <= d.tol)
        assert np.all(d.splits <= splits)
    rough = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, max_splits=0, initial_grid=1)
    assert not rough.converged.all()


def test_exact_on_an_affine_generator(rng):
    """G(z, s) = W [z; s] + b: the distance is a box-constrained least squares in z (scipy's lsq_linear)."""
    w = rng.normal(0, 1, (9, 4))
    b = rng.normal(0, 1, 9)
    g = Network((w,), (b,))
    states = rng.uniform(-1, 1, (5, 2))
    images = rng.normal(0, 2, (5, 9))
    d = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, tol=1e-6)
    for i in range(5):
        target = images[i] - w[:, 2:] @ states[i] - b
        exact = np.sqrt(2 * lsq_linear(w[:, :2], target, bounds=(LOW, HIGH), tol=1e-12).cost)
        assert d.lower[i] <= exact + 1e-9
        assert d.upper[i] >= exact - 1e-9
        assert d.upper[i] - d.lower[i] <= 1e-6
    assert d.converged.all()


def test_state_box_bounds_below_the_fixed_state(rng):
    g, images, states = _problem(rng, n_images=4)
    fixed = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH)
    boxed = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, state_radius=1e-5)
    assert np.all(boxed.lower <= fixed.upper)
    assert np.all(boxed.lower <= boxed.upper)


def test_sound_with_interval_bounds_only(rng):
    """Injected weak bounds (slopes 0, interval constants) still give sound, converging brackets."""
    g, images, states = _problem(rng, n_images=4)

    class Flat:
        def __init__(self, lo, hi):
            b = output_bounds(g, lo, hi, domain=Interval())
            self.A_lower = self.A_upper = np.zeros((len(lo), g.n_outputs, g.n_inputs))
            self.b_lower, self.b_upper = b.lower, b.upper

    def top(lo, hi, c):
        b = output_bounds(g, lo, hi, domain=Interval())
        return np.sum(np.maximum(c * b.lower, c * b.upper), axis=1)

    d = certified_distance(
        g,
        images,
        states,
        latent_lower=LOW,
        latent_upper=HIGH,
        linear_bounds=Flat,
        objective_upper=top,
        max_splits=3000,
        tol=1e-2,
    )
    assert np.all(d.lower <= _dense(g, images, states))
    np.testing.assert_array_equal(d.converged, d.upper - d.lower <= 1e-2)


def test_sampled_distance_grid_and_random(rng):
    g, images, states = _problem(rng, n_images=5)
    grid = sampled_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, samples=100)
    assert grid.samples == 100
    again = sampled_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, samples=100, chunk_rows=7)
    np.testing.assert_allclose(grid.distance, again.distance)
    one_by_one = [
        sampled_distance(g, images[i : i + 1], states[i : i + 1], latent_lower=LOW, latent_upper=HIGH, samples=100)
        for i in range(5)
    ]
    np.testing.assert_allclose(grid.distance, [s.distance[0] for s in one_by_one])
    rand = sampled_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, samples=50, seed=3)
    attained = np.sqrt(((g.evaluate(np.c_[rand.z_best, states]) - images) ** 2).sum(axis=1))
    assert np.all(attained <= rand.distance)
    assert np.all((rand.z_best >= LOW) & (rand.z_best <= HIGH))


def test_images_may_be_given_as_8x16(rng):
    g = random_network(rng, (4, 8, 128))
    states = rng.uniform(-1, 1, (2, 2))
    images = rng.uniform(0, 1, (2, 8, 16))
    flat = sampled_distance(g, images.reshape(2, -1), states, latent_lower=LOW, latent_upper=HIGH, samples=16)
    square = sampled_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, samples=16)
    np.testing.assert_array_equal(flat.distance, square.distance)


def test_input_errors(rng):
    g = random_network(rng, (4, 8, 6))
    states = np.zeros((2, 2))
    with pytest.raises(InputError, match="pixels"):
        certified_distance(g, np.zeros((2, 5)), states, latent_lower=LOW, latent_upper=HIGH)
    with pytest.raises(InputError, match="states"):
        certified_distance(g, np.zeros((3, 6)), states, latent_lower=LOW, latent_upper=HIGH)
    with pytest.raises(InputError, match="inputs"):
        certified_distance(g, np.zeros((2, 6)), np.zeros((2, 3)), latent_lower=LOW, latent_upper=HIGH)
    with pytest.raises(InputError, match="tol"):
        certified_distance(g, np.zeros((2, 6)), states, latent_lower=LOW, latent_upper=HIGH, tol=0)
    with pytest.raises(InputError, match="NaN"):
        sampled_distance(g, np.full((2, 6), np.nan), states, latent_lower=LOW, latent_upper=HIGH)
    with pytest.raises(InputError, match="no images"):
        certified_distance(g, np.zeros((0, 6)), np.zeros((0, 2)), latent_lower=LOW, latent_upper=HIGH)
    with pytest.raises(InputError, match="latent_bound"):
        latent_box(-1)


def test_with_and_without_the_projection_bound(rng):
    g, images, states = _problem(rng, n_images=5)
    plain = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, projection=False)
    d = certified_distance(g, images, states, latent_lower=LOW, latent_upper=HIGH, projection=True)
    dense = _dense(g, images, states)
    assert np.all(d.lower <= dense) and np.all(d.lower <= d.upper)
    assert d.converged.all()
    assert np.all(d.lower <= plain.upper) and np.all(plain.lower <= d.upper)


def test_chunks_in_workers_give_the_results_of_chunks_in_order(rng):
    g, images, states = _problem(rng, n_images=7)
    opts = dict(latent_lower=LOW, latent_upper=HIGH, tol=1e-3, max_splits=200, chunk=3)
    seen = []
    one = certified_distance(g, images, states, progress=lambda done, total: seen.append((done, total)), **opts)
    two = certified_distance(g, images, states, workers=2, **opts)
    assert seen[-1] == (7, 7)
    for field in ("lower", "upper", "z_best", "splits", "converged"):
        np.testing.assert_allclose(getattr(one, field), getattr(two, field), rtol=0, atol=1e-12, err_msg=field)
    # each chunk is the search of those images alone
    alone = certified_distance(
        g, images[3:6], states[3:6], latent_lower=LOW, latent_upper=HIGH, tol=1e-3, max_splits=200
    )
    np.testing.assert_allclose(one.lower[3:6], alone.lower, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="workers"):
        certified_distance(g, images, states, workers=0, **opts)
    with pytest.raises(InputError, match="default bound"):
        certified_distance(g, images, states, workers=2, linear_bounds=lambda lo, hi: None, **opts)


def test_the_search_is_taken_whole_or_by_field_and_runs_the_loop_of_maximize(rng, monkeypatch):
    """`certified_distance` takes one `Search` (default `RECALL_SEARCH`: tol 1e-3, 500 splits) whole or by
    field, and searches with `maximize`'s branch and bound (`BranchAndBound`), splitting at most
    ``batch_size // 2`` sub-boxes a round in all."""
    assert (RECALL_SEARCH.tol, RECALL_SEARCH.max_splits, RECALL_SEARCH.branching) == (1e-3, 500, "widest")
    g, images, states = _problem(rng, n_images=5)
    box = dict(latent_lower=LOW, latent_upper=HIGH)
    whole = certified_distance(g, images, states, RECALL_SEARCH.replace(max_splits=40, batch_size=8), **box)
    seen = []
    select = BranchAndBound.select

    def spy(self):
        chosen = select(self)
        seen.append((type(self).__name__, chosen.size))
        return chosen

    monkeypatch.setattr(BranchAndBound, "select", spy)
    by_field = certified_distance(g, images, states, max_splits=40, batch_size=8, **box)
    for field in ("lower", "upper", "z_best", "converged", "splits"):
        np.testing.assert_array_equal(getattr(whole, field), getattr(by_field, field), err_msg=field)
    maximize(random_network(rng, [3, 6, 1]), -np.ones((2, 3)), np.ones((2, 3)), [1.0], tol=1e-9, max_splits=3)
    assert {kind for kind, _ in seen} == {"_Distance", "_Maximize"}
    assert max(n for kind, n in seen if kind == "_Distance") == 4
    # images wait for room in the window of max_active, and progress counts them as they settle
    seen_progress = []
    windowed = certified_distance(
        g, images, states, max_active=2, progress=lambda done, total: seen_progress.append((done, total)), **box
    )
    np.testing.assert_array_equal(windowed.converged, windowed.upper - windowed.lower <= windowed.tol)
    assert np.all(windowed.lower <= windowed.upper) and seen_progress[-1] == (5, 5)
    assert [done for done, _ in seen_progress] == sorted({done for done, _ in seen_progress})
    with pytest.raises(InputError, match="widest"):
        certified_distance(g, images, states, Search(), **box)
    with pytest.raises(TypeError, match="unknown search setting"):
        certified_distance(g, images, states, boxes_per_image=2, **box)
