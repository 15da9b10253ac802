"""The same bounds, bit for bit, whatever else is in memory: the engine's sums must not depend on where numpy
put the arrays (a vectorised reduction peels a different number of terms at each alignment; seen on an AMD
EPYC with the kernel's reassociating fast-math)."""

import numpy as np

from tests.pipeline._fixtures import write_problem
from verigan.optimize import control_bounds
from verigan.pipeline import load_problem
from verigan.pipeline.bounds_stage import cells
from verigan.pipeline.networks import load_networks


def test_control_bounds_do_not_depend_on_memory_layout(tmp_path):
    problem = load_problem(write_problem(tmp_path / "p", grid=(16, 8)))
    net = load_networks(problem).control
    lo, hi = cells(problem)
    rng = np.random.default_rng(0)
    runs = []
    for k in range(5):
        clutter = [np.empty(int(n)) for n in rng.integers(1, 999, 7 * k)]  # moves later allocations
        r = control_bounds(net, lo[:16], hi[:16], tol=1e-12, max_splits=100, latent_bound=0.8, chunk=2)
        runs.append(np.concatenate([r.phi_min, r.phi_max, r.gap_min, r.gap_max]))
        del clutter
    for other in runs[1:]:
        np.testing.assert_array_equal(other, runs[0])
