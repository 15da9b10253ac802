"""Reachability speed: P1 and P2 on a 128 × 128 table (the paper's grid), synthetic or from a bounds file.

The synthetic table bounds the steering law φ = −0.74 p − 0.44 θ over each cell of p ∈ [−11, 11] m,
θ ∈ [−30, 30]°, widened by ``--widen`` degrees (perfect perception plus a perception error). Prints the time
of each stage (successor boxes, successor graph, P1 search, P2 iteration; best of ``--repeat``), cells per
second, the number of successor edges, the safe share and the P2 convergence step.

    .venv/bin/python bench/reach.py [--bounds bounds.npz] [--n 128] [--widen 1.0] [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from verigan.reach import p1, p2
from verigan.reach.cells import ControlTable, Grid, Partition, load_bounds
from verigan.reach.dynamics import successor_boxes
from verigan.reach.successors import successor_graph


def synthetic(n: int, widen: float) -> ControlTable:
    grid = Grid(np.linspace(-11.0, 11.0, n + 1), np.linspace(-30.0, 30.0, n + 1))
    part = Partition.from_grid(grid)
    lo = -0.74 * part.upper[:, 0] - 0.44 * part.upper[:, 1] - widen
    hi = -0.74 * part.lower[:, 0] - 0.44 * part.lower[:, 1] + widen
    c = part.n_cells
    return ControlTable(part, lo, hi, np.zeros(c), np.zeros(c), np.ones(c, dtype=bool))


def best(f, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bounds", help="a bounds .npz from `verigan bounds` (default: synthetic)")
    ap.add_argument("--n", type=int, default=128, help="synthetic grid: cells per dimension")
    ap.add_argument("--widen", type=float, default=1.0, help="synthetic: widen the bounds by this (degrees)")
    ap.add_argument("--grid-exit", choices=["clamp", "fail"], default="clamp")
    ap.add_argument("--max-steps", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    table = load_bounds(args.bounds).table if args.bounds else synthetic(args.n, args.widen)
    part = table.partition
    shape = part.grid.shape
    c = part.n_cells
    source = args.bounds or f"synthetic, widen {args.widen:g} deg"
    print(f"table       {source}: {shape[0]} x {shape[1]} = {c} cells")

    t_box, (nl, nu) = best(lambda: successor_boxes(part.lower, part.upper, table.phi_min, table.phi_max), args.repeat)
    t_graph, graph = best(lambda: successor_graph(part, nl, nu, grid_exit=args.grid_exit), args.repeat)
    off = part.off_runway()
    t_p1, r1 = best(lambda: p1.solve(graph, off), args.repeat)
    init = p2.initial_set(part, [-10.0, -10.0], [10.0, 10.0], grid_exit=args.grid_exit)
    t_p2, r2 = best(lambda: p2.solve(graph, init, max_steps=args.max_steps), args.repeat)

    rows = [
        ("successor boxes", t_box),
        ("successor graph", t_graph),
        ("P1 (reverse BFS)", t_p1),
        ("P2 (forward sets)", t_p2),
    ]
    for name, t in rows:
        print(f"{name:18s} {1e3 * t:9.1f} ms   {c / t:12,.0f} cells/s")
    total_p1 = t_box + t_graph + t_p1
    print(f"{'P1 end to end':18s} {1e3 * total_p1:9.1f} ms   {c / total_p1:12,.0f} cells/s")
    steps = r2.reach.shape[0] - 1
    print(f"edges       {graph.n_edges:,} ({graph.n_edges / c:.1f} successors per cell)")
    on = ~off
    print(f"P1          {100 * r1.safe[on].mean():.1f}% of on-runway cells safe")
    conv = f"converged at step {r2.converged_step}" if r2.converged_step >= 0 else "not converged"
    print(f"P2          {conv}; {steps} steps, {1e3 * t_p2 / max(steps, 1):.2f} ms per step")


if __name__ == "__main__":
    main()
