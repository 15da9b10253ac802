"""Every bound domain is sound against dense sampling and never looser than its baseline."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests._milp import milp_maximum
from tests._nets import random_network
from verigan import InputError, ProblemError
from verigan.bounds import Interval, Layers, Linear, Zonotope, linear_bounds, objective_upper, output_bounds

DOMAINS = [Interval(), Zonotope(), Linear()]


def _boxes(rng, batch, n, scale):
    lo = rng.uniform(-1, 1, (batch, n))
    return lo, lo + rng.uniform(0, scale, (batch, n))


def _samples(rng, lo, hi, count):
    u = rng.uniform(size=(lo.shape[0], count, lo.shape[1]))
    corners = rng.integers(0, 2, size=(lo.shape[0], count // 4, lo.shape[1])).astype(float)
    pts = np.concatenate([u, corners], axis=1)
    return lo[:, None, :] + (hi - lo)[:, None, :] * pts


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(1, 12), min_size=1, max_size=4),
    n_in=st.integers(1, 4),
    scale=st.sampled_from([1e-3, 0.1, 1.0, 3.0]),
)
def test_domains_are_sound_against_dense_sampling(seed, sizes, n_in, scale):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [n_in, *sizes, 2])
    lo, hi = _boxes(rng, 8, n_in, scale)
    y = net.evaluate(_samples(rng, lo, hi, 400))
    for domain in DOMAINS:
        b = output_bounds(net, lo, hi, domain)
        assert np.all(b.lower[:, None, :] <= y), type(domain).__name__
        assert np.all(y <= b.upper[:, None, :]), type(domain).__name__


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([0.05, 0.5, 2.0]))
def test_zonotope_and_linear_never_looser_than_interval(seed, scale):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 10, 10, 2])
    lo, hi = _boxes(rng, 16, 3, scale)
    box = output_bounds(net, lo, hi, Interval())
    for domain in (Zonotope(), Linear()):
        b = output_bounds(net, lo, hi, domain)
        assert np.all(b.upper <= box.upper + 1e-9), type(domain).__name__
        assert np.all(b.lower >= box.lower - 1e-9), type(domain).__name__
    z = output_bounds(net, lo, hi, Zonotope())
    lin = output_bounds(net, lo, hi, Linear())
    assert np.all(lin.upper <= z.upper + 1e-12) and np.all(lin.lower >= z.lower - 1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_objective_bound_is_sound_and_not_above_the_milp_optimum_plus_looseness(seed):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 6, 6, 2])
    lo, hi = _boxes(rng, 1, 3, 0.8)
    c = rng.normal(size=(1, 2))
    exact = milp_maximum(net, lo[0], hi[0], c[0])
    ob = objective_upper(Layers.of(net), lo, hi, c)
    assert ob.bound[0] >= exact - 1e-9
    assert ob.gradient.shape == ob.direction.shape == (1, 3)
    # the gradient bound dominates finite differences inside the box
    x = lo[0] + (hi[0] - lo[0]) * (0.01 + 0.98 * rng.uniform(size=(200, 3)))
    h = 1e-6
    for d in range(3):
        step = np.zeros(3)
        step[d] = h
        fd = np.abs((net.evaluate(x + step) - net.evaluate(x)) @ c[0]) / h
        assert np.all(fd <= ob.gradient[0, d] * (1 + 1e-6) + 1e-6)
    sampled = (net.evaluate(_samples(rng, lo, hi, 2000))[0] @ c[0]).max()
    assert sampled <= exact + 1e-7


def test_affine_on_the_box_gives_zero_gap(rng):
    net = random_network(rng, [2, 5, 5, 1])
    # all-positive first-layer outputs on a tiny box around a point where every neuron is active
    net = type(net)(
        (np.abs(net.weights[0]), np.abs(net.weights[1]), net.weights[2]),
        (np.abs(net.biases[0]) + 1, np.abs(net.biases[1]) + 1, net.biases[2]),
    )
    lo, hi = np.array([[0.1, 0.2]]), np.array([[0.3, 0.5]])
    corners = np.array([[a, b] for a in (0.1, 0.3) for b in (0.2, 0.5)])
    values = net.evaluate(corners)[:, 0]
    for domain in (Zonotope(), Linear()):
        b = output_bounds(net, lo, hi, domain)
        assert b.upper[0, 0] - values.max() <= 1e-8
        assert values.min() - b.lower[0, 0] <= 1e-8


def test_linear_bounds_enclose_samples(rng):
    net = random_network(rng, [4, 16, 16, 6])
    lo, hi = _boxes(rng, 10, 4, 0.5)
    lb = linear_bounds(net, lo, hi)
    x = _samples(rng, lo, hi, 500)
    y = net.evaluate(x)
    low = np.einsum("bmn,bsn->bsm", lb.A_lower, x) + lb.b_lower[:, None, :]
    high = np.einsum("bmn,bsn->bsm", lb.A_upper, x) + lb.b_upper[:, None, :]
    assert np.all(low <= y) and np.all(y <= high)


def test_domain_clip_is_respected_and_boxes_validated(rng):
    net = random_network(rng, [2, 4, 1]).with_domain([-1, -1], [1, 1])
    b = output_bounds(net, np.array([[-5.0, -5.0]]), np.array([[5.0, 5.0]]))
    y = net.evaluate(_samples(rng, np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]]), 2000))
    assert np.all(b.lower[:, None] <= y) and np.all(y <= b.upper[:, None])
    with pytest.raises(ProblemError):
        output_bounds(net, np.array([[2.0, 0.0]]), np.array([[3.0, 0.5]]))
    with pytest.raises(InputError, match="lower <= upper"):
        output_bounds(net, np.array([[0.5, 0.0]]), np.array([[0.0, 0.5]]))
    with pytest.raises(InputError, match=r"\(B, 2\)"):
        output_bounds(net, np.zeros((1, 3)), np.zeros((1, 3)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.sampled_from([1, 5, 20]), scale=st.sampled_from([0.1, 1.0, 3.0]))
def test_optimised_slopes_are_sound_and_never_looser_than_crown(seed, steps, scale):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 12, 12, 12, 2])
    lo, hi = _boxes(rng, 6, 3, scale)
    c = rng.normal(size=(6, 2))
    layers = Layers.of(net)
    crown = objective_upper(layers, lo, hi, c, alpha_steps=0)
    alpha = objective_upper(layers, lo, hi, c, alpha_steps=steps)
    assert np.all(alpha.bound <= crown.bound + 1e-12)
    sampled = (net.evaluate(_samples(rng, lo, hi, 800)) * c[:, None, :]).sum(axis=2).max(axis=1)
    assert np.all(sampled <= alpha.bound)
    exact = milp_maximum(net, lo[0], hi[0], c[0])
    assert alpha.bound[0] >= exact - 1e-9


def test_optimised_slopes_stay_in_the_unit_interval_and_tighten_a_deep_network(rng):
    from verigan.bounds.linear import backward, optimized_slopes
    from verigan.bounds.zonotope import propagate_zonotope

    net = random_network(rng, [2, 32, 32, 32, 32, 1])
    lo, hi = _boxes(rng, 16, 2, 2.0)
    layers = Layers.of(net)
    zp = propagate_zonotope(layers, lo, hi)
    c = np.ones((16, 1, 1))
    slopes = optimized_slopes(layers, zp.preactivations, lo, hi, c, steps=10)
    assert all(np.all((s >= 0) & (s <= 1)) for s in slopes)
    adaptive = backward(layers, zp.preactivations, lo, hi, c)[0]
    tuned = backward(layers, zp.preactivations, lo, hi, c, lower_slopes=slopes)[0]
    assert np.all(tuned <= adaptive + 1e-12)
    assert np.mean(tuned < adaptive - 1e-9) > 0.5  # optimisation pays on most boxes of a deep network


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_regrouped_zonotope_pass_equals_the_whole_batch_pass(seed):
    """Splitting a batch by rows in use only drops zero rows: the bounds are those of one pass per box."""
    import verigan.bounds.zonotope as zonotope

    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 24, 24, 24, 2])
    layers = Layers.of(net)
    centre = rng.uniform(-1, 1, (40, 3))
    width = 10.0 ** rng.uniform(-3, 0.5, (40, 3))
    lo, hi = centre - width, centre + width
    grouped = zonotope.propagate_zonotope(layers, lo, hi)
    for i in range(0, 40, 7):
        alone = zonotope.propagate_zonotope(layers, lo[i : i + 1], hi[i : i + 1])
        for (l1, u1), (l2, u2) in zip(grouped.preactivations, alone.preactivations, strict=True):
            np.testing.assert_allclose(l1[i], l2[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(u1[i], u2[0], rtol=1e-12, atol=1e-12)
        for a, b in zip(grouped.output_bounds(), alone.output_bounds(), strict=True):
            np.testing.assert_allclose(a[i], b[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(grouped.input_radius[-1][i], alone.input_radius[-1][0], rtol=1e-12, atol=1e-12)


def test_error_generators_are_one_per_unstable_neuron_of_each_box(rng):
    import verigan.bounds.zonotope as zonotope

    net = random_network(rng, [3, 32, 32, 32, 1])
    lo = rng.uniform(-1, 1, (64, 3))
    width = np.where(np.arange(64)[:, None] < 32, 1e-4, 2.0)  # half tiny (stable), half wide
    zp = zonotope.propagate_zonotope(Layers.of(net), lo, lo + width)
    unstable = sum(((l < 0) & (u > 0)).sum(axis=1) for l, u in zp.preactivations)
    # rows beyond a box's own count are padding (zero): no box is charged for another's unstable neurons
    for i in range(64):
        assert np.all(zp.generators[i, 3 + unstable[i] :] == 0)
    assert zp.generators.shape[1] == 3 + unstable.max()
    assert unstable[:32].max() < unstable[32:].min()


def test_attribution_is_a_nonnegative_share_of_the_relaxation_error(rng):
    net = random_network(rng, [4, 16, 16, 1])
    lo, hi = _boxes(rng, 8, 4, 1.0)
    ob = objective_upper(Layers.of(net), lo, hi, np.ones((8, 1)))
    assert ob.attribution.shape == (8, 4) and np.all(ob.attribution >= 0)
    # an input of zero width owes nothing
    hi2 = hi.copy()
    hi2[:, 2] = lo[:, 2]
    assert np.all(objective_upper(Layers.of(net), lo, hi2, np.ones((8, 1))).attribution[:, 2] == 0)


def test_inputs_of_zero_width_carry_no_generator_and_change_nothing(rng):
    net = random_network(rng, [4, 16, 16, 3])
    lo, hi = _boxes(rng, 12, 4, 0.7)
    hi[:, 1] = lo[:, 1]  # input 1 fixed in every box
    lb = linear_bounds(net, lo, hi)
    assert np.all(lb.A_lower[:, :, 1] == 0)
    x = _samples(rng, lo, hi, 400)
    y = net.evaluate(x)
    low = np.einsum("bmn,bsn->bsm", lb.A_lower, x) + lb.b_lower[:, None, :]
    high = np.einsum("bmn,bsn->bsm", lb.A_upper, x) + lb.b_upper[:, None, :]
    assert np.all(low <= y) and np.all(y <= high)
    # the same boxes with input 1 given a tiny width bound the outputs to within that width's effect
    wide = output_bounds(net, lo, hi + np.array([0, 1e-12, 0, 0]), Zonotope())
    fixed = output_bounds(net, lo, hi, Zonotope())
    np.testing.assert_allclose(fixed.lower, wide.lower, atol=1e-9)
    np.testing.assert_allclose(fixed.upper, wide.upper, atol=1e-9)


@pytest.mark.parametrize("domain", DOMAINS, ids=["interval", "zonotope", "linear"])
def test_point_boxes_give_the_network_value(rng, domain):
    """Boxes of zero width in every input (no input generator at all) bound the network's value there."""
    net = random_network(rng, [3, 16, 16, 2])
    x = rng.uniform(-1, 1, (5, 3))
    out = output_bounds(net, x, x, domain)
    y = net.evaluate(x)
    assert np.all(out.lower <= y) and np.all(y <= out.upper)
    np.testing.assert_allclose(out.upper - out.lower, 0, atol=1e-6)


def _float32_pass(net, lo, hi, interval=True):
    from verigan.bounds.zonotope import propagate_zonotope

    return propagate_zonotope(Layers.of(net), lo, hi, np.float32, interval=interval)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(1, 48), min_size=1, max_size=5),
    scale=st.sampled_from([1e-6, 1e-3, 0.1, 1.0, 3.0]),
    offset=st.sampled_from([0.0, 300.0]),
)
def test_float32_zonotope_pass_is_sound_against_dense_sampling(seed, sizes, scale, offset):
    """Generators in float32: the rounding radius keeps every bound sound, corners (where an affine piece
    peaks) included."""
    from verigan.bounds.base import widen

    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, *sizes, 2])
    lo, hi = _boxes(rng, 8, 3, scale)
    lo, hi = lo + offset, hi + offset
    y = net.evaluate(_samples(rng, lo, hi, 400))
    zp = _float32_pass(net, lo, hi)
    lower, upper = widen(*zp.output_bounds())
    assert np.all(lower[:, None, :] <= y) and np.all(y <= upper[:, None, :])
    x = _samples(rng, lo, hi, 200)
    hidden = x
    for (l, u), w, b in zip(zp.preactivations, net.weights, net.biases, strict=False):
        hidden = hidden @ w.T + b
        assert np.all(widen(l, l)[0][:, None, :] <= hidden) and np.all(hidden <= widen(u, u)[1][:, None, :])
        hidden = np.maximum(hidden, 0)


@pytest.mark.parametrize("interval", [True, False])
def test_float32_rounding_radius_is_needed_and_small(rng, interval):
    """On a network that is affine on the boxes (every neuron active), the zonotope is exact, so float32
    generators without the rounding radius cut off the true maximum (the test above can fail); with it the
    bound covers it, and rounding costs under 0.1 % of the output's width. Without the interval pass the
    rounding radius's own product runs in float32 too."""
    from verigan.bounds.base import widen
    from verigan.networks import Network

    sizes = [4, 64, 64, 64, 3]
    weights = [np.abs(rng.normal(0, np.sqrt(2 / a), (b, a))) for a, b in zip(sizes[:-2], sizes[1:-1], strict=True)]
    weights.append(rng.normal(0, np.sqrt(2 / 64), (3, 64)))
    biases = [rng.normal(0, 0.3, b) for b in sizes[1:]]
    biases[-1] -= Network(tuple(weights), tuple(biases)).evaluate(np.full((1, 4), 1.5))[0]  # outputs near 0
    net = Network(tuple(weights), tuple(biases))
    centre = 1.5 + rng.uniform(-0.01, 0.01, (64, 4))
    lo, hi = centre - 0.5, centre + 0.5  # positive inputs, positive weights: every hidden neuron is active
    corners = lo[:, None, :] + (hi - lo)[:, None, :] * np.array(np.meshgrid(*[[0, 1]] * 4)).reshape(4, -1).T
    values = net.evaluate(corners)
    top, bottom = values.max(axis=1), values.min(axis=1)
    single = _float32_pass(net, lo, hi, interval)
    assert all(np.all(l > 0) for l, _ in single.preactivations)
    naive = single.centre + np.abs(single.generators).sum(axis=1, dtype=np.float64)
    assert np.any(widen(naive, naive)[1] < top)
    lower, upper = widen(*single.output_bounds())
    assert np.all(top <= upper) and np.all(lower <= bottom)
    assert np.all(upper - top <= 1e-3 * (top - bottom))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_slope_search_from_any_start_is_sound_and_never_looser_than_crown(seed):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 12, 12, 1])
    lo, hi = _boxes(rng, 4, 3, 1.0)
    c = rng.choice([-1.0, 1.0], size=(4, 1))
    layers = Layers.of(net)
    start = rng.uniform(0, 1, (4, 24))
    crown = objective_upper(layers, lo, hi, c, alpha_steps=0)
    warm = objective_upper(layers, lo, hi, c, alpha_steps=2, start=start)
    assert np.all(warm.bound <= crown.bound + 1e-12)
    assert warm.slopes.shape == (4, 24) and warm.slopes.dtype == np.uint8  # in 1/255: always in [0, 1]
    for i in range(4):
        assert warm.bound[i] >= milp_maximum(net, lo[i], hi[i], c[i]) - 1e-9


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.sampled_from([0, 3]))
def test_linear_bound_of_an_objective_holds_on_every_sub_box(seed, steps):
    """``direction . x + offset`` bounds ``c . f`` on the box, so branch and bound may prune sub-boxes with it."""
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 10, 10, 1])
    lo, hi = _boxes(rng, 4, 3, 1.0)
    c = rng.choice([-1.0, 1.0], size=(4, 1))
    ob = objective_upper(Layers.of(net), lo, hi, c, alpha_steps=steps)
    x = _samples(rng, lo, hi, 500)
    assert np.all(
        (net.evaluate(x) * c[:, None, :]).sum(axis=2) <= (ob.direction[:, None, :] * x).sum(axis=2) + ob.offset[:, None]
    )
    sub_lo, sub_hi = lo + (hi - lo) * 0.5, hi  # an upper-corner sub-box of each box
    linear = ob.offset + (ob.direction * np.where(ob.direction > 0, sub_hi, sub_lo)).sum(axis=1)
    for i in range(4):
        assert linear[i] >= milp_maximum(net, sub_lo[i], sub_hi[i], c[i]) - 1e-9


def test_zonotope_without_the_interval_pass_is_sound_and_reports_no_interval(rng):
    from verigan.bounds.zonotope import propagate_zonotope

    net = random_network(rng, [3, 16, 16, 2])
    lo, hi = _boxes(rng, 6, 3, 0.5)
    layers = Layers.of(net)
    bare = propagate_zonotope(layers, lo, hi, np.float32, interval=False)
    full = propagate_zonotope(layers, lo, hi, np.float32)
    assert bare.interval is None and full.interval is not None
    x = lo[:, None, :] + rng.random((6, 2000, 3)) * (hi - lo)[:, None, :]
    y = net.evaluate(x.reshape(-1, 3)).reshape(6, 2000, 2)
    low, high = bare.output_bounds()
    assert np.all(low[:, None, :] <= y) and np.all(y <= high[:, None, :])
    h = (
        np.maximum(x.reshape(-1, 3) @ layers.weights[0].T + layers.biases[0], 0) @ layers.weights[1].T
        + layers.biases[1]
    )
    l, u = bare.preactivations[1]
    assert np.all(l[:, None, :] <= h.reshape(6, 2000, -1)) and np.all(h.reshape(6, 2000, -1) <= u[:, None, :])


def test_dropping_dead_neurons_changes_no_bound(rng, monkeypatch):
    """The numpy reference's backward passes run on the network without the neurons dead in every box of the batch
    (`Layers.restrict`): the bound, slopes, scores and linear bound are those of the whole network, and
    some neurons were indeed dropped (else the test would prove nothing)."""
    import verigan.bounds.linear as linear
    from verigan.bounds.base import live_neurons
    from verigan.bounds.zonotope import propagate_zonotope

    net = random_network(rng, [3, 48, 48, 48, 2])
    layers = Layers.of(net)
    centre = rng.uniform(-1, 1, (1, 3))
    lo = centre + rng.uniform(-0.05, 0, (24, 3))
    hi = centre + rng.uniform(0, 0.05, (24, 3))
    c = rng.normal(size=(24, 2))
    start = rng.uniform(0, 1, (24, 144))
    zp = propagate_zonotope(layers, lo, hi, np.float32, interval=False)
    live = live_neurons(zp.preactivations)
    assert min(i.size for i in live) < 48  # dead in every box: dropped
    start = np.rint(start * 255).astype(np.uint8)
    restricted = linear.Enclosure(layers, lo, hi, zp).objective_upper(c, 3, start=start)
    monkeypatch.setattr(linear, "live_neurons", lambda pre: [np.arange(u.shape[1]) for _, u in pre])
    whole = linear.Enclosure(layers, lo, hi, zp).objective_upper(c, 3, start=start)
    for name in ("bound", "gradient", "direction", "attribution", "offset"):
        np.testing.assert_allclose(getattr(restricted, name), getattr(whole, name), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(restricted.slopes, whole.slopes, atol=1)  # in 1/255
    sampled = (net.evaluate(_samples(rng, lo, hi, 400)) * c[:, None, :]).sum(axis=2).max(axis=1)
    assert np.all(sampled <= restricted.bound)


def test_candidates_from_a_containing_box_never_loosen_and_stay_sound(rng):
    """Sub-boxes of several parents bounded with ``candidates`` = the live neurons of their parents (what
    branch and bound hands children): never looser than the whole network's bounds
    (a neuron the parent proves dead may still look unstable to the child's own DeepZ pass), at or above the
    MILP optimum, the same live neurons or fewer, and scores close to the whole network's; dropping a neuron
    that is live changes the bounds (else the test would prove nothing)."""
    net = random_network(rng, [3, 16, 16, 16, 2])
    layers = Layers.of(net)
    centre = rng.uniform(-1, 1, (3, 3))
    parent_lo, parent_hi = centre - 0.15, centre + 0.15
    parents = objective_upper(layers, parent_lo, parent_hi, np.ones((3, 2)), alpha_steps=0)
    assert parents.live.shape == (3, 48) and not parents.live.all() and (parents.live != parents.live[0]).any()
    mine = rng.integers(0, 3, 21)  # each box's parent
    corner = parent_lo[mine] + rng.uniform(0, 0.2, (21, 3))
    lo, hi = corner, np.minimum(corner + rng.uniform(0, 0.1, (21, 3)), parent_hi[mine])
    c = rng.normal(size=(21, 2))
    start = rng.uniform(0, 1, (21, 48))
    candidates = parents.live[mine]
    dropped = objective_upper(layers, lo, hi, c, 3, start=start, candidates=candidates)
    whole = objective_upper(layers, lo, hi, c, 3, start=start)
    assert np.all(dropped.bound <= whole.bound + 1e-9 * (1 + np.abs(whole.bound)))
    for i in range(lo.shape[0]):
        assert dropped.bound[i] >= milp_maximum(net, lo[i], hi[i], c[i]) - 1e-9
    assert not np.any(dropped.live & ~candidates) and not np.any(dropped.live & ~whole.live)
    for name in ("direction", "attribution", "offset"):
        np.testing.assert_allclose(getattr(dropped, name), getattr(whole, name), rtol=1e-2, atol=1e-3)
    wrong = candidates.copy()
    wrong[:, np.flatnonzero(dropped.live.any(axis=0))[-1]] = False
    misled = objective_upper(layers, lo, hi, c, 3, start=start, candidates=wrong)
    assert not np.allclose(misled.bound, dropped.bound, rtol=1e-6, atol=1e-9)
