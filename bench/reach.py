"""Reachability: speed of P1/P2 on a table, and the methods' guarantees on a network.

Without ``--network``: P1 and P2 on a 128 × 128 table (the paper's grid), synthetic or from a bounds file. The
synthetic table bounds the steering law φ = −0.74 p − 0.44 θ over each cell of p ∈ [−11, 11] m,
θ ∈ [−30, 30]°, widened by ``--widen`` degrees (perfect perception plus a perception error). Prints the time
of each stage (successor boxes, successor graph, P1 search, P2 iteration; best of ``--repeat``), cells per
second, the number of successor edges, the safe share and the P2 convergence step.

    .venv/bin/python bench/reach.py [--bounds bounds.npz] [--n 128] [--widen 1.0] [--repeat 5]

With ``--network`` (the published conventions: NNet weights only, inputs scaled, φ = −0.74 p̂ − 0.44 θ̂):
for each of ``--methods`` (paper, subcell, unrolled2, unrolled3, ...) the P2 fixed point (cells, control step)
from |p| ≤ 10 m, |θ| ≤ 10°, the P1 safe on-runway cells and the wall time with ``--workers`` processes. The
per-cell table comes from ``--bounds`` (its time is not counted again: give ``--table-seconds`` to add it) or
is computed first. Each method gets a fresh store, so no method reuses another's boxes.

    .venv/bin/python bench/reach.py --network ../shared/models/published/full_mlp_supervised.nnet \
        --bounds published_128.npz --table-seconds 541 --methods paper,subcell,unrolled2,unrolled3 \
        --workers 2 --budget 1200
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


def read_table(path) -> ControlTable:
    """The control table of a ``verigan bounds`` file, or of a ``verigan reach --network`` result (which keeps
    the table it computed: ``phi_min``/``phi_max`` beside the grid's edges)."""
    with np.load(path) as d:
        if "settings" in d.files:
            return load_bounds(path).table
        grid = Grid(d["p_edges"], d["theta_edges"])
        lo, hi = d["phi_min"].ravel(), d["phi_max"].ravel()
    c = grid.n_cells
    return ControlTable(Partition.from_grid(grid), lo, hi, np.full(c, np.nan), np.full(c, np.nan), np.zeros(c, bool))


def best(f, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return min(times), out


PUBLISHED_SCALE = [1.0, 1.0, 6.366468343804353, 17.248858791583547]


def methods_bench(args) -> None:
    """The ``--network`` mode (module docstring)."""
    import tempfile
    from pathlib import Path

    from verigan.cli._options import load_network
    from verigan.optimize.search import Search
    from verigan.pipeline.box_bounds import StoredBounds
    from verigan.pipeline.store import Store
    from verigan.reach import multistep

    net = load_network(Path(args.network), "ignore", PUBLISHED_SCALE).then_affine(np.array([[-0.74, -0.44]]))
    engine = Search(tol=args.tol, max_splits=args.max_splits)
    sub_engine = engine.replace(tol=args.sub_tol or args.tol, max_splits=args.sub_max_splits or args.max_splits)
    tmp = Path(tempfile.mkdtemp(prefix="verigan-bench-reach-"))
    table_seconds = args.table_seconds
    if args.bounds:
        table = read_table(args.bounds)
    else:
        grid = Grid(np.linspace(-11.0, 11.0, args.n + 1), np.linspace(-30.0, 30.0, args.n + 1))
        part = Partition.from_grid(grid)
        start = time.perf_counter()
        with StoredBounds(net, engine, args.latent_bound, Store(tmp / "table"), workers=args.workers) as bf:
            lo, hi = bf(part.lower, part.upper)
        table_seconds = time.perf_counter() - start
        c = part.n_cells
        table = ControlTable(part, lo, hi, np.zeros(c), np.zeros(c), np.ones(c, dtype=bool))
    part = table.partition
    off = part.off_runway()
    init = p2.initial_set(part, [-10.0, -10.0], [10.0, 10.0])
    print(f"table       {part.grid.shape[0]} x {part.grid.shape[1]}, {table_seconds:.0f} s (counted in every total)")
    print(f"engine      table {engine}, sub-cells and boxes {sub_engine}, workers {args.workers}")
    print(f"graph       sub-cells 2^{args.graph_level} per side as nodes, steps in {args.pieces} pieces (not paper)")
    print(
        f"{'method':12s} {'P2 cells':>8s} {'step':>5s} {'P1 safe':>8s} {'boxes':>7s} {'refine s':>9s} {'total s':>8s}"
    )
    for name in args.methods.split(","):
        steps = int(name[len("unrolled") :] or 2) if name.startswith("unrolled") else 1
        start = time.perf_counter()
        if name == "paper":
            edges = multistep.base_edges(table, 1)
            r1, r2 = multistep.solve(edges, off, init, max_steps=args.max_steps)
            boxes = 0
        else:
            store = Store(tmp / name)
            with StoredBounds(net, sub_engine, args.latent_bound, store, workers=args.workers) as bf:
                out = multistep.refine_edges(
                    table, bf, init, steps=steps, max_steps=args.max_steps, max_level=args.max_level,
                    budget=args.budget, batch=args.batch, graph_level=args.graph_level, pieces=tuple(args.pieces),
                    sets_level=args.sets_level,
                    progress=(lambda d: print("   ", d, flush=True)) if args.verbose else None,
                )  # fmt: skip
            r1, r2, boxes = out.p1, out.p2, out.boxes
        seconds = time.perf_counter() - start
        fixed = int(r2.reach[-1].sum()) if r2.converged_step >= 0 else -1
        step = steps * r2.converged_step if r2.converged_step >= 0 else -1
        print(
            f"{name:12s} {fixed:8d} {step:5d} {int(r1.safe[~off].sum()):8d} {boxes:7d} {seconds:9.1f} "
            f"{seconds + table_seconds:8.1f}",
            flush=True,
        )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bounds", help="a bounds .npz from `verigan bounds` (default: synthetic)")
    ap.add_argument("--n", type=int, default=128, help="synthetic grid: cells per dimension")
    ap.add_argument("--widen", type=float, default=1.0, help="synthetic: widen the bounds by this (degrees)")
    ap.add_argument("--grid-exit", choices=["clamp", "fail"], default="clamp")
    ap.add_argument("--max-steps", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--network", help="methods mode: a full network in the published conventions")
    ap.add_argument("--methods", default="paper,subcell,unrolled2,unrolled3")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--budget", type=float, default=None, help="seconds of refinement per method")
    ap.add_argument("--max-level", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--graph-level", type=int, default=2, help="subcell/unrolled: sub-cell graph, 2^L per side")
    ap.add_argument("--sets-level", type=int, default=None, help="subcell/unrolled: P2's sets also on 2^S sub-cells")
    ap.add_argument("--pieces", type=int, nargs=2, default=[2, 8], help="subcell/unrolled: heading, steering pieces")
    ap.add_argument("--latent-bound", type=float, default=0.8)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--max-splits", type=int, default=1000)
    ap.add_argument("--sub-tol", type=float, default=None, help="sub-cells and boxes (default: --tol)")
    ap.add_argument("--sub-max-splits", type=int, default=None, help="sub-cells and boxes (default: --max-splits)")
    ap.add_argument("--table-seconds", type=float, default=0.0, help="time the --bounds table took")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    if args.network:
        methods_bench(args)
        return

    table = read_table(args.bounds) if args.bounds else synthetic(args.n, args.widen)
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
