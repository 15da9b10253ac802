"""Decide a VNN-LIB case: an attack (projected gradient from many starts) racing an input-splitting proof.

A case is an input box and a disjunction of conjunctions of output constraints ``a . y <= b`` (the violation,
`verigan.verify.vnnlib.Case`). The proof keeps a partition of the box into sub-boxes, all of which must be
*excluded*: a sub-box is excluded when, for every disjunct, some one of its constraints cannot hold anywhere on
it, i.e. the sound upper bound ``U`` of ``-a . f`` over the sub-box (`verigan.bounds.linear.objective_upper`,
widened for float64 rounding) satisfies ``U < -b`` (less a few ulps of ``b``, for its decimal rounding). A
disjunct once excluded on a sub-box stays excluded on its pieces. A sub-box not excluded is bisected along the
input with the largest branching score (`verigan.optimize.bab.branching_score`, "mixed") of its least-excluded
disjunct's most promising constraint. ``unsat`` is returned only when the partition is exhausted.

Meanwhile concrete points (sub-box centres, the corners that minimise the linear bounds, and projected-gradient
descents of the disjuncts' residual ``max_i (a_i . f(x) - b_i)`` from the best of many random points, some on
the box's faces, and from the best points so far) are evaluated; a point with residual <= 0 is a candidate
counterexample, which the caller checks (`verigan.verify.check`) before reporting ``sat``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verigan._parallel import one_blas_thread
from verigan._typing import Array, IntArray
from verigan.bounds.base import Layers, widen
from verigan.bounds.linear import ALPHA_STEPS, objective_upper
from verigan.optimize.bab import branching_score
from verigan.verify.vnnlib import Case

RESULTS = ("sat", "unsat", "timeout", "unknown", "error")


BRANCHING = ("mixed", "attribution", "sensitivity", "linear")
"""Branching scores: `verigan.optimize.bab.branching_score`'s three, and ``"linear"``: ``|direction| * width``
(the linear bound's dependence on each input, as α,β-CROWN's input split)."""


@dataclass(frozen=True)
class SearchSettings:
    """Knobs of the search. ``alpha_steps``: the slope search on each sub-box's focus constraint (the one nearest
    excluding it, tried first); ``other_alpha_steps`` on the others, bounded only where the focus fails (0: CROWN's
    slopes; twice the sub-boxes per second on ACAS Xu N_3_3 property 2 for a few percent more of them elsewhere).
    ``full_every``: once the other constraints have excluded less than ``full_share`` of the sub-boxes they were
    bounded on, they are bounded on a sub-box only every that many generations (on ACAS Xu properties 2 and 3
    they excluded 0.1-8 % of the sub-boxes the focus did not, for three bounds each).
    ``attack_starts`` starts of the first attack, the best of ``attack_oversample`` times as many random
    points (`attack`; skipped without
    ``first_attack``); the racing attacks every ``attack_every`` rounds take a quarter as many, plus the best
    point so far and 16 open boxes' centres."""

    batch_size: int = 256
    alpha_steps: int = ALPHA_STEPS
    attack_starts: int = 256
    attack_steps: int = 40
    attack_every: int = 16
    attack_oversample: int = 64
    first_attack: bool = True
    branching: str = BRANCHING[0]
    other_alpha_steps: int = 0
    full_every: int = 3
    full_share: float = 0.05
    seed: int = 0


DEFAULT_SETTINGS = SearchSettings()


@dataclass(frozen=True)
class Outcome:
    """``result`` in ``RESULTS``; ``point`` a candidate counterexample (residual <= 0 in float64) for ``sat``;
    ``boxes`` the sub-boxes bounded; ``pending`` the sub-boxes left open (``lower, upper``) when stopped early."""

    result: str
    point: Array | None = None
    boxes: int = 0
    pending: tuple[Array, Array] | None = None


@dataclass(frozen=True)
class Rows:
    """A case's constraints stacked: ``A`` ``(R, m)``, ``b`` ``(R,)``, ``group`` ``(R,)`` (their disjunct),
    ``limit`` ``(R,)``: a sub-box is excluded by row ``r`` when the upper bound of ``-A_r . f`` is below it."""

    A: Array
    b: Array
    group: IntArray
    n_groups: int
    limit: Array

    @classmethod
    def of(cls, case: Case) -> Rows:
        A = np.concatenate([d.A for d in case.disjuncts])
        b = np.concatenate([d.b for d in case.disjuncts])
        group = np.concatenate([np.full(d.A.shape[0], k) for k, d in enumerate(case.disjuncts)]).astype(np.int64)
        # b was read from decimal text: cover its rounding (half an ulp) with a few ulps to spare
        limit = -b - 4 * np.spacing(np.abs(b))
        return cls(A, b, group, len(case.disjuncts), limit)

    def residuals(self, y: Array) -> Array:
        """Per point ``y`` ``(P, m)`` and disjunct, ``max_i (a_i . y - b_i)`` ``(P, D)`` (-inf for an empty one)."""
        r = y @ self.A.T - self.b
        out = np.full((y.shape[0], self.n_groups), -np.inf)
        for k in range(self.n_groups):
            sel = self.group == k
            if sel.any():
                out[:, k] = r[:, sel].max(axis=1)
        return out


def proof_box(lower: Array, upper: Array) -> tuple[Array, Array]:
    """The box widened outward by one ulp: it contains the box the decimal bounds of the file denote."""
    return np.nextafter(lower, -np.inf), np.nextafter(upper, np.inf)


def forward(layers: Layers, x: Array) -> Array:
    """``f(x)`` in float64 for points ``(P, n)``."""
    h = x
    for k in range(len(layers.weights) - 1):
        h = np.maximum(h @ layers.transposed[k] + layers.biases[k], 0)
    return h @ layers.transposed[-1] + layers.biases[-1]


def _residual_and_gradient(layers: Layers, rows: Rows, x: Array, group: Array) -> tuple[Array, Array]:
    """Residual of disjunct ``group[p]`` at ``x[p]`` and its gradient (of the row attaining the max)."""
    masks, h = [], x
    for k in range(len(layers.weights) - 1):
        h = h @ layers.transposed[k] + layers.biases[k]
        masks.append(h > 0)
        h = np.maximum(h, 0)
    y = h @ layers.transposed[-1] + layers.biases[-1]
    r = y @ rows.A.T - rows.b
    r = np.where(rows.group[None, :] == group[:, None], r, -np.inf)
    top = np.argmax(r, axis=1)
    value = r[np.arange(x.shape[0]), top]
    g = rows.A[top] @ layers.weights[-1]
    for k in range(len(masks) - 1, -1, -1):
        g = (g * masks[k]) @ layers.weights[k]
    return value, g


def descend(layers: Layers, rows: Rows, lower: Array, upper: Array, x: Array, group: Array, steps: int):
    """Projected sign-gradient descent of the residual of disjunct ``group[p]`` from ``x[p]`` inside the box,
    steps shrinking from a fifth of the box to 1e-6 of it; returns the best points and their residuals."""
    width = upper - lower
    value, grad = _residual_and_gradient(layers, rows, x, group)
    for step in np.geomspace(0.2, 1e-6, steps):
        trial = np.clip(x - step * width * np.sign(grad), lower, upper)
        tv, tg = _residual_and_gradient(layers, rows, trial, group)
        better = tv < value
        x = np.where(better[:, None], trial, x)
        value = np.where(better, tv, value)
        grad = np.where(better[:, None], tg, grad)
    return x, value


def attack(layers, rows, lower, upper, starts, steps, rng, seeds=None, oversample=1):
    """Descents from the ``starts`` best of ``starts * oversample`` random points (and from ``seeds``), each on
    every disjunct; the best point found and its residual (min over disjuncts).

    With ``oversample > 1`` a quarter of the random points' coordinates lie on a face of the box: the
    violations of near-ties can be narrow and on a face (ACAS Xu N_1_9 property 7: residuals of -4e-4 on
    outputs near -0.02, with the first input at its bound), where descents from uniform random starts did not
    reach in 116 s and sampling faces first finds them in a fraction of a second."""
    n = lower.size
    x = lower + rng.random((starts * oversample, n)) * (upper - lower)
    if oversample > 1:
        face = rng.random(x.shape) < 0.25
        x = np.where(face, np.where(rng.random(x.shape) < 0.5, lower, upper), x)
        x = x[np.argsort(rows.residuals(forward(layers, x)).min(axis=1), kind="stable")[:starts]]
    if seeds is not None and len(seeds):
        x = np.concatenate([seeds, x])
    x = np.repeat(x, rows.n_groups, axis=0)
    group = np.tile(np.arange(rows.n_groups), x.shape[0] // rows.n_groups)
    x, value = descend(layers, rows, lower, upper, x, group, steps)
    i = int(np.argmin(value))
    return x[i], float(value[i])


class _Pool:
    """Open sub-boxes (a stack: depth first keeps it small) with what their parents learnt: per disjunct the
    still-open flag, the focus row, its warm-start slopes and its linear bound (valid on every sub-box)."""

    def __init__(self, n: int, d: int, width: int):
        self.lo = np.empty((0, n))
        self.hi = np.empty((0, n))
        self.open = np.empty((0, d), dtype=bool)
        self.focus = np.empty((0, d), dtype=np.int64)
        self.slopes = np.empty((0, d, width), dtype=np.uint8)
        self.linear = np.empty((0, d, n + 1))
        self.live = np.empty((0, width), dtype=bool)
        self.dim = np.empty(0, dtype=np.int64)
        self.age = np.empty(0, dtype=np.int64)

    names = ("lo", "hi", "open", "focus", "slopes", "linear", "live", "dim", "age")

    def __len__(self):
        return self.lo.shape[0]

    def push(self, **parts):
        for name in self.names:
            setattr(self, name, np.concatenate([getattr(self, name), parts[name]]))

    def pop(self, k: int) -> dict:
        m = len(self) - min(k, len(self))
        out = {name: getattr(self, name)[m:] for name in self.names}
        for name in self.names:
            setattr(self, name, getattr(self, name)[:m])
        return out


@one_blas_thread()
def search(
    layers: Layers,
    case: Case,
    lower: Array,
    upper: Array,
    *,
    deadline: float,
    settings: SearchSettings = DEFAULT_SETTINGS,
    attack_box: tuple[Array, Array] | None = None,
    stop: Callable[[], bool] | None = None,
    max_rounds: int | None = None,
    min_open: int | None = None,
    min_seconds: float = 0.0,
    accept: Callable[[Array], Array | None] | None = None,
) -> Outcome:
    """Decide the case on the sub-boxes ``lower, upper`` ``(K, n)`` (a partition of, or the whole, proof box).

    Arguments:
        layers: the fused network (the boxes already inside its domain).
        case: the constraints (its box is not read here: ``lower, upper`` are the proof boxes).
        deadline: `time.monotonic` time at which to give up (``timeout``).
        attack_box: the box attacks stay inside (the file's own box; default: the hull of the boxes).
        stop: polled each round; True stops the search (``timeout``: another worker decided the case).
        max_rounds, min_open, min_seconds: stop early (``unknown`` with ``pending`` boxes) after that many
            rounds, or once that many boxes are open after ``min_seconds`` of search: how the caller hands the
            work to other processes (easy cases end before it pays).
        accept: checks a candidate counterexample (residual <= 0 here); returns the point to report, or None
            to go on searching (e.g. when onnxruntime's float32 disagrees).
    """
    begun = time.monotonic()
    rows = Rows.of(case)
    rng = np.random.default_rng(settings.seed)
    lower, upper = np.atleast_2d(lower).astype(np.float64), np.atleast_2d(upper).astype(np.float64)
    n, d, width = lower.shape[1], rows.n_groups, layers.hidden_width
    a_lo, a_hi = attack_box if attack_box is not None else (lower.min(axis=0), upper.max(axis=0))
    pool = _Pool(n, d, width)
    tried = [0, 0]  # sub-boxes the other constraints excluded, of those they were bounded on
    boxes = 0
    best_x, best_r, found = None, np.inf, None

    def consider(points):
        """Evaluate candidate points (clipped into the attack box); True once one violates and is accepted."""
        nonlocal best_x, best_r, found
        points = np.clip(points, a_lo, a_hi)
        r = rows.residuals(forward(layers, points)).min(axis=1)
        order = np.argsort(r, kind="stable")
        if r[order[0]] < best_r:
            best_x, best_r = points[order[0]].copy(), float(r[order[0]])
        for j in order[:4]:
            if not r[j] <= 0:
                break
            x = points[j] if accept is None else accept(points[j])
            if x is not None:
                found = x
                return True
        return False

    if consider((lower + upper) / 2):
        return Outcome("sat", found, 0)
    if settings.first_attack:
        x, r = attack(layers, rows, a_lo, a_hi, settings.attack_starts, settings.attack_steps, rng,
                      oversample=settings.attack_oversample)  # fmt: skip
        if consider(x[None]):
            return Outcome("sat", found, 0)

    def bound(lo, hi, open_, focus, slopes, linear, live, warm, full):
        """Bound the boxes on their open disjuncts (the focus row first, then, on the boxes marked ``full``, the
        others where it fails);
        returns the open flags, focus rows, slopes, linear bounds, live neurons, branching scores and the
        corners minimising the linear bounds (candidate points)."""
        nonlocal boxes
        k = lo.shape[0]
        parent_focus = focus.copy()
        gap = np.full((k, d), np.inf)  # per (box, disjunct): the best row's U - limit (< 0: excluded)
        scores = np.zeros((k, d, n))
        new_live = live.copy()
        corners = []
        # the parent's linear bound of its focus row holds on the child: where it excludes, nothing to bound
        inherited = np.full((k, d), np.inf)
        for g in range(d):
            inherited[:, g] = _inherited(linear[:, g], lo, hi)
        open_ = open_ & ~(inherited < rows.limit[parent_focus])
        for stage in (0, 1):
            pairs = []  # (box, disjunct, row)
            for g in range(d):
                on = np.flatnonzero(open_[:, g])
                if stage == 0:
                    pairs.append(np.stack([on, np.full(on.size, g), focus[on, g]], axis=1))
                else:
                    on = on[full[on]]
                    for r in np.flatnonzero(rows.group == g):
                        sel = on[parent_focus[on, g] != r]
                        pairs.append(np.stack([sel, np.full(sel.size, g), np.full(sel.size, r)], axis=1))
            pairs = np.concatenate(pairs) if pairs else np.empty((0, 3), dtype=np.int64)
            if not pairs.size:
                break
            boxes += np.unique(pairs[:, 0]).size if stage == 0 else 0
            bi, gi, ri = pairs.T
            for s in range(0, bi.size, settings.batch_size):
                e = slice(s, s + settings.batch_size)
                b, g, r = bi[e], gi[e], ri[e]
                ob = objective_upper(
                    layers,
                    lo[b],
                    hi[b],
                    -rows.A[r],
                    settings.alpha_steps if stage == 0 else settings.other_alpha_steps,
                    rows.limit[r],
                    True,
                    slopes[b, g] if warm else None,
                    live[b] if warm else None,
                )
                ub = np.where(r == parent_focus[b, g], np.minimum(ob.bound, inherited[b, g]), ob.bound)
                margin = ub - rows.limit[r]
                new_live[b] &= ob.live
                corners.append(np.where(ob.direction >= 0, hi[b], lo[b]))
                # per (box, disjunct): the row nearest exclusion becomes the focus, with its slopes and linear bound
                better = margin < gap[b, g]
                bb, gg = b[better], g[better]
                gap[bb, gg] = margin[better]
                focus[bb, gg] = r[better]
                slopes[bb, gg] = ob.slopes[better]
                linear[bb, gg] = np.concatenate([ob.direction, ob.offset[:, None]], axis=1)[better]
                sc = _score(settings.branching, ob, hi[b] - lo[b])
                scores[bb, gg] = sc[better]
            entering = open_.any(axis=1).sum()
            open_ = open_ & ~(gap < 0)
            if stage == 1:
                tried[0] += entering - open_.any(axis=1).sum()
                tried[1] += entering
        # a box's branching score: its open disjunct furthest from exclusion, at that disjunct's best row
        far = np.argmax(np.where(open_, gap, -np.inf), axis=1)
        score = scores[np.arange(k), far]
        return open_, focus, slopes, linear, new_live, score, corners

    def children(part):
        """Bisect boxes along their chosen inputs; the halves inherit what the parent learnt."""
        lo, hi, dim = part["lo"], part["hi"], part["dim"]
        idx = np.arange(lo.shape[0])
        cut = (lo[idx, dim] + hi[idx, dim]) / 2
        ok = (cut > lo[idx, dim]) & (cut < hi[idx, dim])
        left_hi, right_lo = hi.copy(), lo.copy()
        left_hi[idx, dim] = cut
        right_lo[idx, dim] = cut
        out = {name: np.concatenate([part[name], part[name]]) for name in _Pool.names}
        out["lo"] = np.concatenate([lo, right_lo])
        out["hi"] = np.concatenate([left_hi, hi])
        return out, np.concatenate([ok, ok])

    def settle(part, warm=True):
        """Bound boxes, drop the excluded ones, choose the split input of the others and push them."""
        # the other constraints on every failing sub-box while they pay (exclude enough of those they are tried
        # on), else every full_every generations
        every = 1 if tried[1] < 200 or tried[0] > settings.full_share * tried[1] else settings.full_every
        full = part["age"] + 1 >= every
        open_, focus, slopes, linear, live, score, corners = bound(
            part["lo"], part["hi"], part["open"].copy(), part["focus"].copy(), part["slopes"].copy(),
            part["linear"].copy(), part["live"], warm, full
        )  # fmt: skip
        keep = open_.any(axis=1)
        lo, hi = part["lo"][keep], part["hi"][keep]
        points = [(part["lo"] + part["hi"]) / 2, *corners]
        w = hi - lo
        s = np.where(w > 0, score[keep], -1.0)
        s = np.where((s.max(axis=1, keepdims=True) <= 0) & (w > 0), w, s)  # no score: the widest input
        pool.push(
            lo=lo,
            hi=hi,
            open=open_[keep],
            focus=focus[keep],
            slopes=slopes[keep],
            linear=linear[keep],
            live=live[keep],
            dim=np.argmax(s, axis=1),
            age=np.where(full, 0, part["age"] + 1)[keep],
        )
        return np.concatenate(points)

    k0 = lower.shape[0]
    root = dict(
        lo=lower,
        hi=upper,
        open=np.ones((k0, d), dtype=bool),
        focus=np.tile(np.array([np.flatnonzero(rows.group == g)[0] for g in range(d)]), (k0, 1)),
        slopes=np.full((k0, d, width), 0, dtype=np.uint8),
        linear=np.zeros((k0, d, n + 1)),
        live=np.ones((k0, width), dtype=bool),
        dim=np.zeros(k0, dtype=np.int64),
        age=np.full(k0, settings.full_every, dtype=np.int64),
    )
    root["linear"][:, :, n] = np.inf
    if consider(settle(root, warm=False)):
        return Outcome("sat", found, boxes)
    rounds = 0
    while len(pool):
        if time.monotonic() > deadline or (stop is not None and stop()):
            return Outcome("timeout", None, boxes, (pool.lo, pool.hi))
        handoff = min_open is not None and len(pool) >= min_open and time.monotonic() >= begun + min_seconds
        if (max_rounds is not None and rounds >= max_rounds) or handoff:
            return Outcome("unknown", None, boxes, (pool.lo, pool.hi))
        rounds += 1
        part, ok = children(pool.pop(settings.batch_size // 2))
        if not ok.all():  # a box too small to bisect in float64 and still not excluded: undecidable here
            if consider(part["lo"][~ok]):
                return Outcome("sat", found, boxes)
            return Outcome("unknown", None, boxes, (pool.lo, pool.hi))
        points = settle(part)
        if consider(points):
            return Outcome("sat", found, boxes)
        if rounds % settings.attack_every == 0:
            # race: descend from the best point so far, from the centres of open boxes, and from new random starts
            assert best_x is not None  # set by the first consider() (the centre), whose residual is below inf
            seeds = [best_x[None]]
            if len(pool):
                take = rng.choice(len(pool), size=min(len(pool), 16), replace=False)
                seeds.append((pool.lo[take] + pool.hi[take]) / 2)
            x, r = attack(layers, rows, a_lo, a_hi, settings.attack_starts // 4, settings.attack_steps, rng,
                          np.concatenate(seeds), settings.attack_oversample)  # fmt: skip
            if consider(x[None]):
                return Outcome("sat", found, boxes)
    return Outcome("unsat", None, boxes)


def _score(rule: str, ob, width: Array) -> Array:
    if rule == "linear":
        return np.abs(ob.direction) * width
    return branching_score(rule, ob.attribution, ob.gradient * width)


def _inherited(linear: Array, lo: Array, hi: Array) -> Array:
    """The parent's linear bound ``direction . x + offset`` maximised over each child box (sound, widened)."""
    n = lo.shape[1]
    a, off = linear[:, :n], linear[:, n]
    with np.errstate(invalid="ignore"):
        centre = off + (a * (lo + hi) / 2).sum(axis=1)
        up = widen(centre, centre + (np.abs(a) * (hi - lo) / 2).sum(axis=1))[1]
    return np.where(np.isfinite(off), up, np.inf)
