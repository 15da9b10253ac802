"""Benchmark: per-cell control bounds on the published full_mlp_supervised network.

Prints cells/s, sub-boxes per cell, the converged fraction and the gap distribution for verigan's batched
branch and bound, and the same figures for a plain serial per-cell DeepZ branch and bound with the paper's
rules (below, `paper_serial`), run side by side on the same cells; and, for a sample of cells, how the gap
falls as the split budget grows.

    python bench/bounds.py                      # 1,024-cell random subset (long), baseline on 16 of them
    python bench/bounds.py --cells 64 --baseline-cells 4 --budgets 1000 10000
    python bench/bounds.py --full               # the whole 128 x 128 table (hours on 2 cores)
    python bench/bounds.py --hardest 60 --table bounds.npz   # the paper's rules on a table's worst bounds
"""

from __future__ import annotations

import argparse
import heapq
import time
from pathlib import Path

import numpy as np

from verigan.bounds import Layers, Zonotope
from verigan.bounds.linear import ALPHA_STEPS
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.optimize import cell_boxes, control_bounds
from verigan.optimize.bab import BRANCHING

NETWORK = Path(__file__).resolve().parents[2] / "shared" / "models" / "published" / "full_mlp_supervised.nnet"


def paper_serial(network, lower, upper, *, sense, tol=1e-4, max_splits=1000):
    """The paper's priority optimisation for one box: DeepZ bounds, split the widest dimension, serial.

    A max-heap of sub-boxes by their DeepZ upper bound; the concrete value at each box centre is the
    lower bound; stop when bound - best <= tol or after ``max_splits`` splits. Returns (value, bound, splits).
    """
    layers = Layers.of(network)
    zono = Zonotope()
    sign = 1.0 if sense == "max" else -1.0

    def bound(lo, hi):
        b = zono.propagate(layers, lo[None], hi[None])
        return sign * (b.upper[0, 0] if sense == "max" else b.lower[0, 0])

    def value(x):
        return sign * network.evaluate(x)[0]

    best = value((lower + upper) / 2)
    heap = [(-bound(lower, upper), 0, lower, upper)]
    splits, counter = 0, 1
    while heap:
        ub = -heap[0][0]
        if ub - best <= tol or splits >= max_splits:
            return sign * best, sign * max(ub, best), splits
        _, _, lo, hi = heapq.heappop(heap)
        d = int(np.argmax(hi - lo))
        cut = (lo[d] + hi[d]) / 2
        for a, b in (
            (lo, np.where(np.arange(lo.size) == d, cut, hi)),
            (np.where(np.arange(lo.size) == d, cut, lo), hi),
        ):
            best = max(best, value((a + b) / 2))
            child = bound(a, b)
            if child > best:
                heapq.heappush(heap, (-child, counter, a, b))
                counter += 1
        splits += 1
    return sign * best, sign * best, splits


def hardest(network, table: Path, k: int, max_splits: int) -> None:
    """The paper's rules on the ``k`` largest ``gap_min`` and ``k`` largest ``gap_max`` of a bounds table: where
    the table is loosest, is the paper's bound ever tighter?"""
    from verigan.reach.cells import load_bounds

    t = load_bounds(table)
    cells, latent = t.table.partition, float(t.settings.get("latent_bound", 0.8))
    looser = []
    start = time.perf_counter()
    for sense, gap, ours in (("min", t.table.gap_min, t.table.phi_min), ("max", t.table.gap_max, t.table.phi_max)):
        for c in np.argsort(np.nan_to_num(gap, nan=-1.0))[::-1][:k]:
            lo, hi = cell_boxes(cells.lower[c : c + 1], cells.upper[c : c + 1], latent)
            _, bound, _ = paper_serial(network, lo[0], hi[0], sense=sense, max_splits=max_splits)
            looser.append(bound - ours[c] if sense == "min" else ours[c] - bound)
    looser = np.array(looser)
    print(f"paper's rules on the {k} largest gaps of each sense in {table} ({time.perf_counter() - start:.0f} s):")
    print(
        f"  verigan looser by more than 1e-4 on {np.sum(looser > 1e-4)} of {looser.size} bounds; tighter by a "
        f"median {np.median(-looser):.3f} deg (least {np.min(-looser):.3g}, most {np.max(-looser):.3g})"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--network", type=Path, default=NETWORK)
    ap.add_argument("--cells", type=int, default=1024, help="random cells of the 128 x 128 grid")
    ap.add_argument("--full", action="store_true", help="all 16,384 cells")
    ap.add_argument("--baseline-cells", type=int, default=16)
    ap.add_argument("--budgets", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument("--budget-cells", type=int, default=8)
    ap.add_argument("--max-splits", type=int, default=1000)
    ap.add_argument("--branching", default=BRANCHING[0], choices=BRANCHING)
    ap.add_argument("--alpha-steps", type=int, default=ALPHA_STEPS)
    ap.add_argument("--workers", type=int, default=2, help="processes for verigan's run (one BLAS thread each)")
    ap.add_argument("--compare", action="store_true", help="also run CROWN slopes + smear branching on the cells")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hardest", type=int, default=0, help="only: the paper's rules on --table's K largest gaps")
    ap.add_argument("--table", type=Path, help="a `verigan bounds` file of this network (for --hardest)")
    args = ap.parse_args()
    if not args.network.exists():
        raise SystemExit(f"skip: {args.network} not found (needs ../shared/models/published)")

    net = load_nnet(args.network, normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    net = net.then_affine([[-0.74, -0.44]])
    if args.hardest:
        if args.table is None:
            raise SystemExit("--hardest needs --table")
        return hardest(net, args.table, args.hardest, args.max_splits)
    p_edges, t_edges = np.linspace(-11, 11, 129), np.linspace(-30, 30, 129)
    rng = np.random.default_rng(args.seed)
    all_cells = np.array([(i, j) for i in range(128) for j in range(128)])
    cells = all_cells if args.full else all_cells[rng.choice(len(all_cells), args.cells, replace=False)]
    lo = np.stack([p_edges[cells[:, 0]], t_edges[cells[:, 1]]], axis=1)
    hi = np.stack([p_edges[cells[:, 0] + 1], t_edges[cells[:, 1] + 1]], axis=1)

    def report(name, seconds, n_cells, splits, converged, gaps):
        print(f"{name}: {n_cells} cells in {seconds:.1f} s = {n_cells / seconds:.3f} cells/s")
        print(f"  splits per bound: median {np.median(splits):.0f}, max {np.max(splits):.0f}")
        print(f"  both bounds converged: {np.mean(converged):.1%} of cells; single bounds: {np.mean(gaps <= 1e-4):.1%}")
        q = np.quantile(gaps, [0.5, 0.9, 0.99, 1.0])
        print(f"  gap (deg): median {q[0]:.2e}, p90 {q[1]:.2e}, p99 {q[2]:.2e}, max {q[3]:.3g}")

    print(
        f"network {args.network.name}, latent 0.8, tol 1e-4, max splits {args.max_splits}, {args.branching} branching, "
        f"{args.alpha_steps} alpha steps"
    )
    engine = dict(max_splits=args.max_splits, branching=args.branching, alpha_steps=args.alpha_steps)
    t0 = time.perf_counter()
    cb = control_bounds(net, lo, hi, workers=args.workers, **engine)
    t_verigan = time.perf_counter() - t0
    gaps = np.concatenate([cb.gap_min, cb.gap_max])
    report("verigan batched B&B", t_verigan, len(cells), cb.n_splits.ravel(), cb.converged, gaps)
    print(f"  bounds within 1e-2 of the best attained value: {np.mean(gaps <= 1e-2):.1%}")
    if args.compare:
        t0 = time.perf_counter()
        old = control_bounds(
            net, lo, hi, max_splits=args.max_splits, branching="sensitivity", alpha_steps=0, workers=args.workers
        )
        t_old = time.perf_counter() - t0
        old_gaps = np.concatenate([old.gap_min, old.gap_max])
        report(
            "same loop, CROWN slopes + smear branching",
            t_old,
            len(cells),
            old.n_splits.ravel(),
            old.converged,
            old_gaps,
        )
        print(f"  bounds within 1e-2: {np.mean(old_gaps <= 1e-2):.1%}; time ratio {t_old / t_verigan:.2f}x")

    nb = min(args.baseline_cells, len(cells))
    if nb:
        box_lo, box_hi = cell_boxes(lo[:nb], hi[:nb], 0.8)
        t0 = time.perf_counter()
        out = [
            paper_serial(net, box_lo[i], box_hi[i], sense=s, max_splits=args.max_splits)
            for i in range(nb)
            for s in ("min", "max")
        ]
        t_base = time.perf_counter() - t0
        splits = np.array([o[2] for o in out])
        base_gaps = np.array([abs(o[1] - o[0]) for o in out])
        conv = (base_gaps[0::2] <= 1e-4) & (base_gaps[1::2] <= 1e-4)
        report("paper rules, serial DeepZ", t_base, nb, splits, conv, base_gaps)
        sub = np.concatenate([cb.gap_min[:nb], cb.gap_max[:nb]])
        print(f"speed ratio (same {nb} cells, per cell): {(t_base / nb) / (t_verigan / len(cells)):.1f}x")
        paper_min, paper_max = np.array([o[1] for o in out[0::2]]), np.array([o[1] for o in out[1::2]])
        looser = np.concatenate([paper_min - cb.phi_min[:nb], cb.phi_max[:nb] - paper_max])
        print(
            f"  verigan looser than the paper's rules: max {looser.max():.2e} deg, {np.sum(looser > 1e-4)} of "
            f"{looser.size} bounds by more than 1e-4; tighter by median {np.median(-looser):.3f} deg"
        )
        both = np.mean(cb.converged[:nb])
        print(f"  verigan on those cells: both converged {both:.1%}, median gap {np.median(sub):.2e}")

    nc = min(args.budget_cells, len(cells))
    for budget in args.budgets:
        t0 = time.perf_counter()
        r = control_bounds(net, lo[:nc], hi[:nc], **{**engine, "max_splits": budget})
        g = np.concatenate([r.gap_min, r.gap_max])
        print(
            f"budget {budget:>6} splits, {nc} cells: both converged {r.converged.mean():.1%}, "
            f"single {np.mean(g <= 1e-4):.1%}, median gap {np.median(g):.2e}, max {g.max():.3g}, "
            f"{time.perf_counter() - t0:.1f} s"
        )


if __name__ == "__main__":
    main()
