"""The whole pipeline on a `Problem`: per-cell control bounds (stored, resumable), P1 and P2, recall on a
held-out rendered set, closed-loop simulations, then ``summary.json`` and the HTML report.

Control bounds are computed in fixed chunks of ``settings.chunk_size`` cells (flat C order of the grid), each
chunk one independent `control_bounds` call with the same settings. A cell's search does not depend on which
cells share its call, but its float rounding does (the bound calls batch sub-boxes of several cells): fixing
the chunks makes each chunk's result a function of the chunk alone, so a resumed, multi-process (``workers``)
or Ray run gives exactly the results of one uninterrupted process.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path
from typing import Any

import numpy as np

from verigan._errors import InputError, ProblemError, StoreError, VeriganError
from verigan._parallel import in_processes, on_ray
from verigan.networks.network import Network
from verigan.pipeline.problem import Problem, Settings, load_dynamics
from verigan.pipeline.store import Store, key_of, write_bytes_atomic, write_npz_atomic

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: stage is "bounds", "recall" or "simulate"."""

STORE_VERSION = 7
SIM_STARTS_P = (-8.0, -4.0, 0.0, 4.0, 8.0)
"""Closed-loop simulation starts, crosstrack error (m), heading 0°."""
SIM_DURATION = 20.0
"""Seconds simulated."""


def _noop(stage: str, done: int, total: int) -> None:
    del stage, done, total


@dataclass(frozen=True, eq=False)
class Networks:
    """The loaded networks of a problem.

    Attributes:
        control: (z1, z2, s1, s2) -> φ (degrees), one output: what the control bounds bound.
        generator: (z1, z2, s1, s2) -> image as the controller sees it (image_scale · G + shift), or None.
        controller: image -> outputs (p̂, θ̂), or None.
        sources: name -> {"file", "sha256"} of every file read.
    """

    control: Network
    generator: Network | None
    controller: Network | None
    sources: dict


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load(source, problem: Problem, key: str) -> tuple[Network, dict]:
    """One network of the problem, with its provenance; errors name the configuration and the key."""
    from verigan.networks import embedded
    from verigan.networks.nnet import load_nnet, scale_inputs

    if source.embedded:
        name = source.file.split(":", 1)[1]
        filename = "controller.nnet" if name == "controller" else f"generator_{name}.nnet"
        path = resources.files("verigan") / "data" / "models" / filename
        if not path.is_file():
            raise InputError(
                f"verigan/data/models/{filename}: the shipped networks are missing from this installation",
                hint="they are trained by `verigan train` and shipped with verigan; until then run a "
                "problem of your own: `verigan run examples/taxi.toml`",
            )
        net = embedded.embedded_controller() if name == "controller" else embedded.embedded_generator(name)
        return net, {"file": source.file, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    path = Path(source.file)
    try:
        if path.suffix.lower() == ".nnet":
            net = load_nnet(path, normalization=source.nnet_normalization, input_scale=source.input_scale)
        elif path.suffix.lower() == ".onnx":
            from verigan.networks.onnx import load_onnx

            net = load_onnx(path)
        else:
            from verigan.networks.torch import load_pt

            net = load_pt(path)
        if source.input_scale is not None and path.suffix.lower() != ".nnet":
            net = scale_inputs(net, source.input_scale, source=path)
    except VeriganError as e:
        raise ProblemError(f"{problem.source}: {key}: {e}", hint=e.hint) from None
    return net, {"file": str(path), "sha256": _sha256(path)}


def load_networks(problem: Problem) -> Networks:
    """Load and chain the problem's networks, checking that their dimensions fit.

    Raises:
        ProblemError: a network that does not load, a generator that does not take (z1, z2, s1, s2), a
            generator whose image size is not the controller's input, or coefficients that do not match the
            outputs (the message names the configuration file and the key).
    """
    from verigan.networks.compose import compose

    where = problem.source
    coeffs = np.asarray(problem.coeffs, dtype=np.float64)
    sources = {}
    if problem.network is not None:
        full, sources["network"] = _load(problem.network, problem, "network")
        first, generator, controller = full, None, None
        outputs, out_key = full, "network"
    else:
        g, sources["generator"] = _load(problem.generator, problem, "generator")
        c, sources["controller"] = _load(problem.controller, problem, "controller")
        first, outputs, out_key = g, c, "controller"
        if g.n_outputs != c.n_inputs:
            raise ProblemError(
                f"{where}: generator gives {g.n_outputs} pixels but controller takes {c.n_inputs} inputs"
            )
        n = g.n_outputs
        generator = g.then_affine(problem.image_scale * np.eye(n), np.full(n, problem.image_shift))
        controller = c
        full = compose(
            g,
            c,
            image_scale=problem.image_scale,
            image_shift=problem.image_shift,
            names=("generator", "controller"),
        )
    key = "network" if problem.network is not None else "generator"
    if first.n_inputs != 4:
        raise ProblemError(
            f"{where}: {key} takes {first.n_inputs} inputs; expected 4: latent (z1, z2) then the state "
            f"({', '.join(problem.state_names)})"
        )
    if outputs.n_outputs == coeffs.size:
        control = full.then_affine(coeffs[None, :])
    elif outputs.n_outputs == 1 and problem.network is not None and problem.coeffs == ():
        control = full
    else:
        raise ProblemError(
            f"{where}: coeffs has {coeffs.size} coefficients but {out_key} has {outputs.n_outputs} outputs "
            "(φ = coeffs · outputs; give coeffs = [] for a network whose one output is φ)"
        )
    if controller is not None and controller.n_outputs != 2:
        controller = None  # the simulations need (p̂, θ̂); the verification does not
    return Networks(control, generator, controller, sources)


def cells(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (C, 2) of the grid's cells, flat C order (i1 · n2 + i2)."""
    from verigan.reach.cells import Grid

    return Grid(*problem.edges()).cell_boxes()


def bounds_key(problem: Problem, control: Network) -> str:
    """The store key of the control bounds: network weights, grid, latent box and B&B settings."""
    s = problem.settings
    weights = [a for layer in zip(control.weights, control.biases, strict=True) for a in layer]
    transforms = [np.asarray(x, dtype=np.float64) for x in (control.input_offset, control.input_scale) if x is not None]
    domain = [] if control.domain is None else [np.asarray(d, dtype=np.float64) for d in control.domain]
    settings = {
        "stage": "bounds",
        "version": STORE_VERSION,
        "edges": [e.tolist() for e in problem.edges()],
        "latent_bound": problem.latent_bound,
        **s.search.key_fields(),
        "chunk_size": s.chunk_size,
    }
    return key_of(settings, *weights, *transforms, *domain)


def chunk_bounds(control: Network, lower, upper, settings: Settings, latent_bound: float, progress=None) -> dict:
    """Control bounds of one chunk of cells: one independent `control_bounds` call -> arrays to store."""
    from verigan.optimize import control_bounds

    r = control_bounds(
        control,
        lower,
        upper,
        settings.search,
        latent_bound=latent_bound,
        progress=progress,
        chunk=max(1, len(lower)),  # the stored chunk is one search, whatever its size
    )
    return {
        "phi_min": r.phi_min,
        "phi_max": r.phi_max,
        "gap_min": r.gap_min,
        "gap_max": r.gap_max,
        "converged": r.converged,
        "n_splits": r.n_splits,
    }


def _chunk_job(args):
    control, lower, upper, settings, latent_bound = args
    return chunk_bounds(control, lower, upper, settings, latent_bound)


_CHUNK_KEYS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits")


def compute_bounds(
    problem: Problem,
    control: Network,
    store: Store,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: Progress = _noop,
) -> tuple[dict[str, np.ndarray], dict]:
    """Per-cell control bounds of the whole grid, reusing stored chunks and storing each new one at once.

    Returns:
        (arrays of the flat grid: phi_min, phi_max, gap_min, gap_max (C,), converged (C,), n_splits (C, 2);
        info: key, chunk counts).
    """
    s = problem.settings
    lower, upper = cells(problem)
    n = lower.shape[0]
    key = bounds_key(problem, control)
    store.open(key, {"stage": "bounds", "problem": problem.to_dict(), "cells": n})
    spans = [(i, slice(a, min(a + s.chunk_size, n))) for i, a in enumerate(range(0, n, s.chunk_size))]
    done = store.chunks(key)
    for i, chunk in done.items():
        size = spans[i][1].stop - spans[i][1].start if i < len(spans) else -1
        if any(k not in chunk for k in _CHUNK_KEYS) or any(chunk[k].shape[:1] != (size,) for k in _CHUNK_KEYS):
            raise StoreError(
                f"{store.folder(key)}/chunk-{i:05d}.npz: not a chunk of this grid "
                f"(expected {size} cells with {', '.join(_CHUNK_KEYS)})",
                hint="delete the file; the run recomputes that chunk",
            )
        lo, hi = chunk["phi_min"], chunk["phi_max"]
        if not (np.issubdtype(lo.dtype, np.floating) and np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(
            lo > hi
        ):
            raise StoreError(
                f"{store.folder(key)}/chunk-{i:05d}.npz: control bounds that are not finite or have phi_min > phi_max",
                hint="delete the file; the run recomputes that chunk",
            )
    todo = [(i, sl) for i, sl in spans if i not in done]
    counter = [sum(sl.stop - sl.start for i, sl in spans if i in done)]
    progress("bounds", counter[0], n)

    def finished(i, arrays):
        store.put(key, i, arrays)
        done[i] = arrays

    if todo and (ray_address is not None or workers > 1):
        jobs = [(control, lower[sl], upper[sl], s, problem.latent_bound) for _, sl in todo]
        if ray_address is not None:
            results = on_ray(_chunk_job, jobs, ray_address)
        else:
            results = in_processes(_chunk_job, jobs, workers)
        for k, arrays in results:
            i, sl = todo[k]
            finished(i, arrays)
            counter[0] += sl.stop - sl.start
            progress("bounds", counter[0], n)
    else:
        for i, sl in todo:
            base = counter[0]
            seen = [0]

            def inner(which, part, base=base, seen=seen):
                seen[0] += len(which)
                progress("bounds", base + seen[0], n)

            finished(i, chunk_bounds(control, lower[sl], upper[sl], s, problem.latent_bound, inner))
            counter[0] = base + (sl.stop - sl.start)
            progress("bounds", counter[0], n)
    arrays = {k: np.concatenate([done[i][k] for i, _ in spans]) for k in _CHUNK_KEYS}
    info = {
        "key": key,
        "chunks": len(spans),
        "computed_chunks": len(todo),
        "reused_chunks": len(spans) - len(todo),
    }
    return arrays, info


def reachability(problem: Problem, table) -> dict:
    """P1 and P2 from a control table (`verigan.reach.analysis`, as `verigan reach`); the dynamics is the taxi
    model or the problem's own function."""
    from verigan.reach import analysis, successors

    part = table.partition
    grid_exit = problem.settings.grid_exit
    unusable = None
    if problem.taxi:
        graph, unusable = analysis.taxi_graph(table, grid_exit=grid_exit)
    else:
        lo, hi = user_successor_boxes(problem, part.lower, part.upper, table.phi_min, table.phi_max)
        graph = successors.successor_graph(part, lo, hi, grid_exit=grid_exit)
    failure = part.failure(problem.safe_lower, problem.safe_upper)
    r = analysis.solve(
        graph, part, failure, problem.initial_lower, problem.initial_upper, max_steps=problem.max_steps,
        unusable=unusable,
    )  # fmt: skip
    return {"graph": r.graph, "p1": r.p1, "p2": r.p2, "failure": r.failure, "unusable": r.unusable, "result": r}


def refined_reachability(problem: Problem, table, paper: dict, control, store, bounds_key, workers, progress) -> dict:
    """P1 and P2 by `verigan.reach.multistep` (``problem.reach``): sub-cell or unrolled edges refined with the
    network; the paper's verdicts stay beside them (``paper``) for the report's comparison."""
    from verigan.pipeline.box_bounds import StoredBounds
    from verigan.reach import multistep, p2

    rs, s = problem.reach, problem.settings
    steps = rs.steps_per_edge if rs.method == "unrolled" else 1
    usable, _ = usable_table(table)
    init = p2.initial_set(usable.partition, problem.initial_lower, problem.initial_upper, grid_exit=s.grid_exit)
    bounds = StoredBounds(control, {"bounds_key": bounds_key}, s.search, problem.latent_bound, store, workers=workers)
    with bounds as bounds_fn:
        out = multistep.refine_edges(
            usable, bounds_fn, init, steps=steps, max_steps=problem.max_steps, max_level=rs.max_level,
            grid_exit=s.grid_exit, budget=None if math.isinf(rs.budget) else rs.budget,
            progress=lambda d: progress("refine", d["round"], d["round"] + 1),
        )  # fmt: skip
        boxes = {"computed": bounds_fn.computed, "stored": bounds_fn.found}
    safe_on = paper["p1"].safe[~paper["failure"]]
    return {
        **paper,
        "graph": out.edges.graph,
        "p1": out.p1,
        "p2": out.p2,
        "paper": {"p1": paper["p1"], "p2": paper["p2"]},
        "refinement": {
            "rounds": out.rounds,
            "boxes": out.boxes,
            "boxes_computed": boxes["computed"],
            "stopped": out.stopped,
            "paper_p1_safe_cells": int(safe_on.sum()),
            "paper_p2_final_cells": int(paper["p2"].reach[-1].sum()),
            "paper_p2_converged_step": int(paper["p2"].converged_step),
        },
    }


def usable_table(table):
    """`verigan.reach.analysis.usable`: the table with the cells the corner rule cannot use made unknown."""
    from verigan.reach.analysis import usable

    return usable(table)


def user_successor_boxes(problem: Problem, lower, upper, phi_min, phi_max):
    """Call the problem's dynamics function on the cells with bounds (NaN rows for the rest); check it."""
    fn = load_dynamics(problem.dynamics, source=problem.source)
    known = np.isfinite(phi_min) & np.isfinite(phi_max)
    idx = np.flatnonzero(known)
    out_lo = np.full(lower.shape, np.nan)
    out_hi = np.full(upper.shape, np.nan)
    if idx.size == 0:
        return out_lo, out_hi
    where = f"{problem.source}: dynamics {problem.dynamics!r}"
    try:
        result = fn(lower[idx].copy(), upper[idx].copy(), phi_min[idx].copy(), phi_max[idx].copy())
    except VeriganError:
        raise
    except Exception as e:  # noqa: BLE001 - user code
        raise ProblemError(f"{where}: raised {type(e).__name__}: {e}") from None
    if not (isinstance(result, tuple) and len(result) == 2):
        raise ProblemError(f"{where}: must return (lower (C, 2), upper (C, 2)), got {type(result).__name__}")
    lo, hi = (np.asarray(a, dtype=np.float64) for a in result)
    if lo.shape != (idx.size, 2) or hi.shape != (idx.size, 2):
        raise ProblemError(f"{where}: returned shapes {lo.shape} and {hi.shape}, expected ({idx.size}, 2) each")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
        raise ProblemError(f"{where}: returned boxes that are not finite or have lower > upper")
    out_lo[idx], out_hi[idx] = lo, hi
    return out_lo, out_hi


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


def compute_recall(problem: Problem, generator: Network, store: Store, progress: Progress = _noop) -> dict:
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
            "tol": s.recall_tol,
            "max_splits": s.recall_max_splits,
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
    spans = [(i, slice(a, min(a + s.recall_chunk, n))) for i, a in enumerate(range(0, n, s.recall_chunk))]
    done = store.chunks(key)
    progress("recall", sum(sl.stop - sl.start for i, sl in spans if i in done), n)
    for i, sl in spans:
        if i in done:
            continue
        r = certified_distance(
            generator,
            images[sl],
            states[sl, :2],
            latent_lower=lo,
            latent_upper=hi,
            tol=s.recall_tol,
            max_splits=s.recall_max_splits,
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
    arrays = {k: np.concatenate([done[i][k] for i, _ in spans]) for k in done[spans[0][0]]} if spans else {}
    generated = generator.evaluate(np.c_[arrays["z_best"], states[:, :2]]).reshape(images.shape)
    return {"images": images, "states": states, "key": key, "generated": generated, **arrays}


def simulations(problem: Problem, nets: Networks) -> dict:
    """Closed-loop runs from `SIM_STARTS_P` on rendered and on generated images (the paper's Fig. 7)."""
    from verigan.simulate.trajectories import generated_observer, rendered_observer, simulate

    s = problem.settings
    generator, controller = nets.generator, nets.controller
    if generator is None or controller is None:
        raise ValueError("the simulations need the problem's own generator and controller")
    coeffs = (problem.coeffs[0], problem.coeffs[1])  # the taxi's steering law
    runs = {}
    for name, observe in (
        ("rendered", rendered_observer(s.seed)),
        ("generated", generated_observer(generator, latent_bound=problem.latent_bound, seed=s.seed)),
    ):
        runs[name] = simulate(controller, observe, np.array(SIM_STARTS_P), 0.0, duration=SIM_DURATION, coeffs=coeffs)
    return runs


def versions() -> dict:
    out: dict[str, str | None] = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("verigan", "numpy", "scipy", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _share(mask, within) -> float | None:
    return float(mask[within].mean()) if within.any() else None


def run(
    problem: Problem,
    out: Path,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: Progress = _noop,
) -> dict:
    """Run every stage and write ``out/summary.json``, ``out/report.html`` and ``out/bounds.npz``.

    Arguments:
        problem: what to verify and how hard (`Problem.settings`).
        out: the output folder; ``out/store`` keeps finished chunks, so a rerun or a restart after a kill
            reuses them.
        workers: processes for the control bounds (results identical to 1); ray_address: use Ray instead.
        progress: ``progress(stage, done, total)``.

    Returns:
        The summary (as written to summary.json).
    """
    from verigan.reach.analysis import reach_arrays
    from verigan.reach.cells import ControlTable, Grid, Partition, bounds_arrays

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; the output is a folder (report.html, summary.json, store/)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create the output folder ({e.strerror})") from None
    store = Store(out / "store")
    timings = {}
    start = time.perf_counter()
    nets = load_networks(problem)
    timings["load"] = time.perf_counter() - start

    start = time.perf_counter()
    b, info = compute_bounds(problem, nets.control, store, workers=workers, ray_address=ray_address, progress=progress)
    timings["bounds"] = time.perf_counter() - start
    p_edges, t_edges = problem.edges()
    grid = Grid(p_edges, t_edges)
    table = ControlTable(
        Partition.from_grid(grid), b["phi_min"], b["phi_max"], b["gap_min"], b["gap_max"], b["converged"]
    )
    bounds_path = out / "bounds.npz"
    cells = {**b, "n_splits_min": b["n_splits"][:, 0], "n_splits_max": b["n_splits"][:, 1]}
    settings = json.dumps(problem.to_dict(), sort_keys=True)
    write_npz_atomic(bounds_path, bounds_arrays(grid, cells, settings=settings, settings_hash=info["key"]))

    start = time.perf_counter()
    reach = reachability(problem, table)
    reach_path = out / "reach.npz"  # the successor graph of the table, in the layout of `verigan reach`
    init = (problem.initial_lower, problem.initial_upper)
    write_npz_atomic(reach_path, reach_arrays(reach["result"], grid, *init, max_steps=problem.max_steps, margin=0.0))
    if problem.reach.method != "paper":
        reach = refined_reachability(problem, table, reach, nets.control, store, info["key"], workers, progress)
    timings["reach"] = time.perf_counter() - start
    r1, r2 = reach["p1"], reach["p2"]
    on = ~reach["failure"]
    s = problem.settings

    recall = None
    skipped = {}
    if nets.generator is None:
        skipped["recall"] = skipped["simulate"] = "a full network was given (no generator of its own)"
    elif not problem.taxi:
        skipped["recall"] = skipped["simulate"] = "the rendered observations exist for the taxi problem only"
    elif nets.generator.n_outputs != 128:
        skipped["recall"] = skipped["simulate"] = "the renderer makes 8×16 images; the generator's differ"
    if "recall" not in skipped and s.recall_images > 0 and nets.generator is not None:
        start = time.perf_counter()
        recall = compute_recall(problem, nets.generator, store, progress)
        timings["recall"] = time.perf_counter() - start
    elif "recall" not in skipped:
        skipped["recall"] = "recall_images = 0"
    runs = None
    if "simulate" not in skipped and s.simulate and nets.controller is not None:
        start = time.perf_counter()
        progress("simulate", 0, 1)
        runs = simulations(problem, nets)
        progress("simulate", 1, 1)
        timings["simulate"] = time.perf_counter() - start
    elif "simulate" not in skipped:
        skipped["simulate"] = "simulate = false" if not s.simulate else "the controller does not give (p̂, θ̂)"

    steps = problem.reach.steps_per_edge if problem.reach.method == "unrolled" else 1
    converged_step = steps * int(r2.converged_step) if r2.converged_step >= 0 else -1
    gaps = np.concatenate([b["gap_min"], b["gap_max"]])
    known = np.isfinite(gaps)
    summary: dict[str, Any] = {
        "problem": problem.name,
        "source": problem.source,
        "headline": {
            "p1_safe_share": _share(r1.safe, on),
            "p1_safe_cells": int(r1.safe.sum()),
            "p1_cells_inside_safe_set": int(on.sum()),
            "p2_converged_step": converged_step if converged_step >= 0 else None,
            "p2_convergence_time_s": float(converged_step) if converged_step >= 0 else None,
            "p2_final_cells": int(r2.reach[-1].sum()),
            "reach_method": problem.reach.method,
            "steps_per_edge": steps,
            "r_max": s.r_max,
            "recall_certified_lower": None if recall is None else float(np.mean(recall["upper"] <= s.r_max)),
            "recall_certified_upper": None if recall is None else float(np.mean(recall["lower"] <= s.r_max)),
            "recall_sampled": None if recall is None else float(np.mean(recall["sampled"] <= s.r_max)),
        },
        "bounds": {
            "cells": int(table.phi_min.size),
            "both_converged_share": float(b["converged"].mean()),
            "median_gap_deg": float(np.median(gaps[known])) if known.any() else None,
            "max_gap_deg": float(gaps[known].max()) if known.any() else None,
            "unknown_cells": int(table.unknown().sum()),
            "unusable_cells": int(reach["unusable"].sum()),
            "store_key": info["key"],
            "chunks": info["chunks"],
            "computed_chunks": info["computed_chunks"],
            "reused_chunks": info["reused_chunks"],
        },
        "reach": {
            "edges": int(reach["graph"].n_edges),
            "p2_steps": int(r2.reach.shape[0] - 1),
            "p2_left_grid": bool(r2.left_grid.any()),
            "p2_reached_unknown": bool(r2.reached_unknown.any()),
            "method": problem.reach.method,
            "steps_per_edge": steps,
            **reach.get("refinement", {}),
        },
        "recall": None
        if recall is None
        else {
            "images": int(len(recall["upper"])),
            "converged_share": float(recall["converged"].mean()),
            "median_upper": float(np.median(recall["upper"])),
            "store_key": recall["key"],
        },
        "simulate": None
        if runs is None
        else {
            name: {
                "starts_p_m": list(SIM_STARTS_P),
                "duration_s": SIM_DURATION,
                "stayed_on_runway": int((np.abs(t.p).max(axis=1) <= 10.0).sum()),
                "final_abs_p_m": [float(v) for v in np.abs(t.p[:, -1])],
                "final_p_m": [float(v) for v in t.p[:, -1]],
                "final_theta_deg": [float(v) for v in t.theta[:, -1]],
            }
            for name, t in runs.items()
        },
        "skipped": skipped,
        "settings": problem.to_dict(),
        "run": {"workers": workers, "ray": ray_address},
        "networks": nets.sources,
        "versions": versions(),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "files": {},
    }
    start = time.perf_counter()
    figures = _figures(problem, grid, table, reach, recall, runs)
    from verigan.report.html import report_page

    summary["timings_s"]["report"] = round(time.perf_counter() - start, 3)
    summary["timings_s"]["total"] = round(sum(v for k, v in summary["timings_s"].items()), 3)
    summary["files"] = {
        "report": str(out / "report.html"),
        "summary": str(out / "summary.json"),
        "bounds": str(bounds_path),
        "reach": str(reach_path),
        "store": str(store.root),
    }
    page = report_page(summary, figures)
    write_bytes_atomic(out / "report.html", page.encode())
    write_bytes_atomic(out / "summary.json", (json.dumps(summary, indent=2, default=_json_default) + "\n").encode())
    return summary


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    raise TypeError(f"not JSON-able: {type(value).__name__}")


def _figures(problem, grid, table, reach, recall, runs) -> dict:
    """The report's figures, in order: title -> matplotlib Figure."""
    from verigan.report import reach_figures as rf

    shape = grid.shape
    r1, r2 = reach["p1"], reach["p2"]
    figs = {
        "P1: cells certified safe": rf.safe_map(
            grid.p_edges, grid.theta_edges, r1.safe.reshape(shape), reach["failure"].reshape(shape)
        ),
        "P2: reachable sets": rf.reachable_sets(
            grid.p_edges,
            grid.theta_edges,
            r2.reach.reshape((-1, *shape)),
            int(r2.converged_step),
            steps_per_edge=problem.reach.steps_per_edge if problem.reach.method == "unrolled" else 1,
        ),
        "Control bounds": _bounds_figure(grid, table, problem),
    }
    if recall is not None:
        from verigan.recall import Distances, extremes, radii, recall_curve
        from verigan.report import recall_figures as qf

        d = Distances(
            recall["lower"],
            recall["upper"],
            recall["z_best"],
            recall["converged"],
            recall["splits"],
            problem.settings.recall_tol,
        )
        r = radii(d.upper)
        figs["Recall curve"] = qf.recall_curves(r, {"generator": (recall_curve(d.upper, r), recall_curve(d.lower, r))})
        figs["Distance histogram"] = qf.distance_histograms({"generator": d})
        closest, furthest = extremes(d.upper, k=4)
        pick = np.r_[closest, furthest]
        # the generated images are the attained points of the certified upper bounds, drawn for comparison
        figs["Closest and furthest held-out images"] = qf.image_pairs(
            recall["images"][pick],
            recall["generated"][pick],
            d.upper[pick],
            [f"closest {i + 1}" for i in range(len(closest))] + [f"furthest {i + 1}" for i in range(len(furthest))],
        )
    if runs is not None:
        from verigan.report import simulate_figures as sf

        figs["Closed-loop trajectories"] = sf.trajectories(runs)
        figs["Controller predictions"] = sf.predictions(runs)
    return figs


def _bounds_figure(grid, table, problem):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    shape = grid.shape
    for ax, name, values in ((axes[0], "φ_min", table.phi_min), (axes[1], "φ_max", table.phi_max)):
        v = values.reshape(shape)
        mesh = ax.pcolormesh(grid.p_edges, grid.theta_edges, np.ma.masked_invalid(v).T, cmap="coolwarm", shading="flat")
        fig.colorbar(mesh, ax=ax, label=f"{name} (deg)")
        ax.set_xlabel(f"{problem.state_names[0]}")
        ax.set_title(f"certified {name} per cell")
    axes[0].set_ylabel(f"{problem.state_names[1]}")
    return fig
