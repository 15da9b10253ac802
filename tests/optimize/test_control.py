"""Per-cell control bounds contain every attained φ, on a small random controller and on the published one."""

import numpy as np
import pytest

from tests._nets import random_network
from tests._shared import published
from verigan import InputError
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.optimize import control_bounds


def _attained(net, lo, hi, rng, count=3000):
    u = rng.uniform(size=(lo.shape[0], count, 2))
    s = lo[:, None, :] + (hi - lo)[:, None, :] * u
    z = rng.uniform(-0.8, 0.8, size=(lo.shape[0], count, 2))
    return net.evaluate(np.concatenate([z, s], axis=2))[..., 0]


def test_random_controller_bounds_are_sound_and_progress_reports_every_cell(rng):
    net = random_network(rng, [4, 12, 12, 1])
    lo = np.array([[-1.0, -5.0], [0.0, 0.0], [2.0, 10.0]])
    hi = lo + np.array([0.5, 2.0])
    seen = []
    cb = control_bounds(net, lo, hi, tol=1e-4, max_splits=500, progress=lambda cells, part: seen.extend(cells))
    assert sorted(seen) == [0, 1, 2]
    phi = _attained(net, lo, hi, rng)
    assert np.all(cb.phi_min <= phi.min(axis=1)) and np.all(phi.max(axis=1) <= cb.phi_max)
    assert np.all(cb.gap_min >= 0) and np.all(cb.gap_max >= 0)
    assert np.all(cb.converged == ((cb.gap_min <= 1e-4) & (cb.gap_max <= 1e-4)))
    for point, bound, gap in ((cb.argmin, cb.phi_min, cb.gap_min), (cb.argmax, cb.phi_max, -cb.gap_max)):
        np.testing.assert_allclose(net.evaluate(point)[:, 0], bound + gap, atol=1e-9)


def test_two_output_network_is_refused(rng):
    with pytest.raises(InputError, match="control-law coefficients"):
        control_bounds(random_network(rng, [4, 3, 2]), np.zeros((1, 2)), np.ones((1, 2)))


def test_published_network_cells_are_sound(rng):
    path = published("full_mlp_supervised.nnet")
    net = load_nnet(path, normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE).then_affine([[-0.74, -0.44]])
    p_edges, t_edges = np.linspace(-11, 11, 129), np.linspace(-30, 30, 129)
    cells = [(64, 64), (10, 100), (120, 5)]
    lo = np.array([[p_edges[i], t_edges[j]] for i, j in cells])
    hi = np.array([[p_edges[i + 1], t_edges[j + 1]] for i, j in cells])
    cb = control_bounds(net, lo, hi, max_splits=60)
    phi = _attained(net, lo, hi, rng, count=20000)
    assert np.all(cb.phi_min <= phi.min(axis=1)) and np.all(phi.max(axis=1) <= cb.phi_max)


def test_results_do_not_depend_on_workers_chunks_or_batches():
    """Every sub-box is bounded on its own (the compiled kernel) and every problem's search is its own, so the
    bounds are identical bit for bit whatever the worker count, the chunks of cells and the batch size."""
    path = published("full_mlp_supervised.nnet")
    net = load_nnet(path, normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE).then_affine([[-0.74, -0.44]])
    p_edges, t_edges = np.linspace(-11, 11, 129), np.linspace(-30, 30, 129)
    cells = [(64, 60 + j) for j in range(6)]
    lo = np.array([[p_edges[i], t_edges[j]] for i, j in cells])
    hi = np.array([[p_edges[i + 1], t_edges[j + 1]] for i, j in cells])
    one = control_bounds(net, lo, hi, max_splits=40, chunk=6)
    for other in (
        control_bounds(net, lo, hi, max_splits=40, chunk=3, workers=2),
        control_bounds(net, lo, hi, max_splits=40, chunk=2),
        control_bounds(net, lo, hi, max_splits=40, chunk=6, batch_size=16),
    ):
        for name in ("phi_min", "phi_max", "gap_min", "gap_max", "n_splits"):
            np.testing.assert_array_equal(getattr(one, name), getattr(other, name), err_msg=name)
