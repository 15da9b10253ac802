"""``verigan verify``: decide VNN-LIB properties of ONNX networks (one instance, or a VNN-COMP instances file)."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import click

from verigan._errors import InputError, StoreError, read_text
from verigan.cli._options import workers_option

HEADER = ["onnx", "vnnlib", "result", "seconds"]


def _load_instances(path: Path) -> list[tuple[str, str, float | None]]:
    """``onnx,vnnlib[,timeout]`` rows (no header, as VNN-COMP writes them; paths relative to the file's folder)."""
    text = read_text(path, "CSV text")
    rows = []
    for line_no, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) not in (2, 3):
            raise InputError(f"{path}: line {line_no}: expected onnx,vnnlib[,timeout], got {len(row)} fields")
        timeout = None
        if len(row) == 3:
            try:
                timeout = float(row[2])
            except ValueError:
                raise InputError(f"{path}: line {line_no}: timeout {row[2]!r} is not a number") from None
            if not timeout > 0 or timeout == float("inf"):
                raise InputError(f"{path}: line {line_no}: timeout {row[2]!r} must be positive and finite")
        rows.append((row[0].strip(), row[1].strip(), timeout))
    if not rows:
        raise InputError(f"{path}: no instances")
    return rows


def _load_results(out: Path, instances) -> list[list[str]]:
    """The finished rows of an earlier run into ``out`` (they must be the first instances, in order)."""
    from verigan.verify.search import RESULTS

    if not out.exists():
        return []
    try:
        rows = list(csv.reader(out.read_text().splitlines()))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise StoreError(f"{out}: cannot read the results file ({type(e).__name__})") from None
    if not rows or rows[0] != HEADER:
        raise StoreError(f"{out}: not a results file (its header is not {','.join(HEADER)}); give another --out")
    done: list[list[str]] = []
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != 4 or row[2] not in RESULTS:
            raise StoreError(f"{out}: line {k}: corrupt row {','.join(row)!r} (delete the file to start over)")
        try:
            float(row[3])
        except ValueError:
            raise StoreError(f"{out}: line {k}: seconds {row[3]!r} is not a number") from None
        i = len(done)
        if i >= len(instances) or (row[0], row[1]) != instances[i][:2]:
            raise StoreError(
                f"{out}: line {k}: {row[0]},{row[1]} is not instance {i + 1} of the instances file "
                "(the results belong to another one; give another --out)"
            )
        done.append(row)
    return _until_error(done)


def _until_error(done):
    """Rows before the first error (errored instances are run again)."""
    out = []
    for r in done:
        if r[2] == "error":
            break
        out.append(r)
    return out


def _write_counterexample(path: Path, cx) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(cx.vnncomp())
    except OSError as e:
        raise InputError(f"{path}: cannot write the counterexample ({e.strerror})") from None


def _run_one(onnx_path: Path, vnnlib_path: Path, timeout: float, workers, settings):
    from verigan.networks.onnx import load_onnx
    from verigan.verify.solve import solve
    from verigan.verify.vnnlib import load_vnnlib

    started = time.monotonic()
    network = load_onnx(onnx_path)
    prop = load_vnnlib(vnnlib_path)
    return solve(network, prop, onnx_path=onnx_path, timeout=timeout, workers=workers, settings=settings,
                 started=started)  # fmt: skip


def _bounds(onnx_path: Path, vnnlib_path: Path, max_splits: int, tol: float) -> None:
    """Print certified min and max of every output and every constraint's linear form over the input set."""
    from verigan.networks.onnx import load_onnx
    from verigan.verify.ranges import output_ranges
    from verigan.verify.vnnlib import load_vnnlib

    ranges = output_ranges(load_onnx(onnx_path), load_vnnlib(vnnlib_path), max_splits=max_splits, tol=tol)
    click.echo(f"{'form':<28} {'certified min':>20} {'attained min':>20} {'attained max':>20} "
               f"{'certified max':>20}  gaps (min, max)")  # fmt: skip
    for r in ranges:
        gaps = f"{r.attained_min - r.certified_min:.2g} {r.certified_max - r.attained_max:.2g}"
        click.echo(f"{r.name:<28} {r.certified_min!r:>20} {r.attained_min!r:>20} {r.attained_max!r:>20} "
                   f"{r.certified_max!r:>20}  {gaps}{'' if r.converged else '  (not converged)'}")  # fmt: skip


@click.command("verify")
@click.argument("net", required=False, type=click.Path(path_type=Path))
@click.argument("prop", required=False, type=click.Path(path_type=Path))
@click.option(
    "--timeout", type=float, default=None, help="Seconds per instance (default 116, or the instances file's)."
)
@workers_option("Processes for the proofs.")
@click.option("--counterexample", "counterexample", type=click.Path(path_type=Path), default=None,
              help="Write a sat instance's counterexample here (VNN-COMP's format).")  # fmt: skip
@click.option("--instances", type=click.Path(path_type=Path), default=None,
              help="A VNN-COMP instances file (onnx,vnnlib,timeout; paths relative to its folder).")  # fmt: skip
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Results CSV of --instances (resumable).")
@click.option("--counterexamples", type=click.Path(path_type=Path), default=None,
              help="Folder for the counterexamples of --instances.")  # fmt: skip
@click.option("--bounds", "bounds", is_flag=True, help="Print certified min and max of the outputs instead.")
@click.option("--max-splits", type=int, default=1000, show_default=True, help="Bisections per bound (--bounds).")
@click.option("--tol", type=float, default=1e-4, show_default=True, help="Gap at which a bound is done (--bounds).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the attacks.")
def cli(net, prop, timeout, workers, counterexample, instances, out, counterexamples, bounds, max_splits, tol, seed):
    """Decide VNN-LIB properties of ONNX networks (sat: a counterexample exists; unsat: proved none).

    \b
      verigan verify NET.onnx PROP.vnnlib [--timeout 116] [--workers N] [--counterexample FILE]
      verigan verify --instances INSTANCES.csv --out results.csv [--counterexamples DIR] [--workers N]
      verigan verify NET.onnx PROP.vnnlib --bounds
    """
    from verigan.verify.search import SearchSettings
    from verigan.verify.solve import Workers

    if timeout is not None and not (0 < timeout < float("inf")):
        raise InputError(f"--timeout {timeout:g}: must be positive and finite")
    settings = SearchSettings(seed=seed)
    if instances is not None:
        if net is not None or prop is not None:
            raise InputError("give either NET PROP or --instances, not both")
        if out is None:
            raise InputError("--instances needs --out results.csv")
        if counterexample is not None or bounds:
            raise InputError("--counterexample and --bounds take NET PROP, not --instances")
        _run_instances(instances, out, counterexamples, timeout, workers, settings)
        return
    if net is None or prop is None:
        raise InputError("give NET.onnx PROP.vnnlib, or --instances INSTANCES.csv --out results.csv")
    if out is not None or counterexamples is not None:
        raise InputError("--out and --counterexamples go with --instances")
    if bounds:
        if max_splits < 0 or not tol > 0:
            raise InputError("--max-splits must be >= 0 and --tol positive")
        _bounds(net, prop, max_splits, tol)
        return
    with Workers(workers) as pool:
        verdict = _run_one(net, prop, 116.0 if timeout is None else timeout, pool, settings)
    line = f"{verdict.result} {verdict.seconds:.2f}s"
    if verdict.counterexample is not None:
        line += " x=[" + ", ".join(repr(float(v)) for v in verdict.counterexample.x) + "]"
        if counterexample is not None:
            _write_counterexample(counterexample, verdict.counterexample)
    click.echo(line)


def _run_instances(instances: Path, out: Path, cx_dir, timeout, workers, settings) -> None:
    from verigan._errors import VeriganError
    from verigan.verify.solve import Workers, instance_name

    rows = _load_instances(instances)
    done = _load_results(out, rows)
    folder = instances.parent
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(HEADER)
            w.writerows(done)
    except OSError as e:
        raise InputError(f"--out {out}: cannot write ({e.strerror})") from None
    counts: dict[str, int] = {}
    for r in done:
        counts[r[2]] = counts.get(r[2], 0) + 1
    if done:
        click.echo(f"{out}: {len(done)} of {len(rows)} instances already done; resuming", err=True)
    with Workers(workers) as pool:
        for i in range(len(done), len(rows)):
            onnx, vnnlib, row_timeout = rows[i]
            limit = timeout if timeout is not None else (row_timeout or 116.0)
            started = time.monotonic()
            try:
                verdict = _run_one(folder / onnx, folder / vnnlib, limit, pool, settings)
                result, seconds = verdict.result, verdict.seconds
                if verdict.counterexample is not None and cx_dir is not None:
                    _write_counterexample(Path(cx_dir) / instance_name(onnx, vnnlib), verdict.counterexample)
            except VeriganError as e:
                click.echo(f"verigan: error: {e}", err=True)
                result, seconds = "error", time.monotonic() - started
            except Exception as e:  # a bug on one instance: say so, record it, go on with the others
                click.echo(f"verigan: internal error on {onnx} {vnnlib}: {type(e).__name__}: {e}", err=True)
                result, seconds = "error", time.monotonic() - started
            with open(out, "a", newline="") as f:
                csv.writer(f).writerow([onnx, vnnlib, result, f"{seconds:.3f}"])
            counts[result] = counts.get(result, 0) + 1
            summary = " ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            click.echo(f"[{i + 1}/{len(rows)}] {onnx} {vnnlib}: {result} {seconds:.2f}s ({summary})", err=True)
