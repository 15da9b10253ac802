"""VNN-COMP's ACAS Xu benchmark: verigan verify against nnenum on the same instances, same machine, same run.

    python bench/acasxu.py [--instances ../shared/acasxu/acasxu_instances.csv] [--out bench-out/acasxu]
        [--nets 1_1,3_3] [--props 1,2] [--timeout 116] [--workers 2] [--no-nnenum]

verigan runs as ``verigan verify --instances`` does (in this process, ``--workers`` worker processes kept for
the whole run; each instance's time is from reading its files to its verdict). nnenum (stanleybak/nnenum,
installed in its own venv, e.g. /work/venv-nnenum with the source in /work/nnenum-src: ``--nnenum-python``,
``--nnenum-src``) runs as VNN-COMP and its own ``examples/acasxu/acasxu_all.py`` run it: one
``python -m nnenum.nnenum ONNX VNNLIB TIMEOUT OUT 2`` process per instance with OPENBLAS_NUM_THREADS=1, its
time the process's wall time (which includes its start-up, measured once and printed). The instances run in
turn, verigan then nnenum, into ``verigan.csv`` and ``nnenum.csv`` in ``--out`` (resumable: a rerun skips the
rows there). ``--nets``/``--props`` run a subset (the file's instances on those networks and properties).

Prints, per tool, solved / unsat / sat / timeout / other counts and the total and median seconds, and every
instance where the two tools' solved answers differ (a soundness emergency for one of them).
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INSTANCES = ROOT.parent / "shared" / "acasxu" / "acasxu_instances.csv"
NNENUM_RESULTS = {"holds": "unsat", "violated": "sat", "timeout": "timeout", "unknown": "unknown"}


def _subset(instances: Path, nets, props, out: Path) -> Path:
    rows = [r for r in csv.reader(instances.read_text().splitlines()) if r]
    keep = []
    for r in rows:
        net = Path(r[0]).stem.removeprefix("ACASXU_run2a_").removesuffix("_batch_2000")
        prop = Path(r[1]).stem.removeprefix("prop_")
        if (nets is None or net in nets) and (props is None or prop in props):
            keep.append(r)
    path = out / "instances.csv"
    # the paths stay relative to the original folder: write absolute ones
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        for r in keep:
            w.writerow([str(instances.parent / r[0]), str(instances.parent / r[1]), *r[2:]])
    return path


def _read(path: Path) -> list[list[str]]:
    return list(csv.reader(path.read_text().splitlines()))[1:] if path.exists() else []


def _append(path: Path, row: list[str]) -> None:
    if not path.exists():
        path.write_text("onnx,vnnlib,result,seconds\n")
    with open(path, "a", newline="") as f:
        csv.writer(f).writerow(row)


def _verigan(onnx: str, vnnlib: str, timeout: float, pool, cx_dir: Path) -> tuple[str, float]:
    """One instance, as ``verigan verify --instances`` runs it (the worker pool already started)."""
    from verigan.cli.verify import _run_one, _write_counterexample
    from verigan.verify.search import SearchSettings
    from verigan.verify.solve import instance_name

    v = _run_one(Path(onnx), Path(vnnlib), timeout, pool, SearchSettings())
    if v.counterexample is not None:
        _write_counterexample(cx_dir / instance_name(onnx, vnnlib), v.counterexample)
    return v.result, v.seconds


def _nnenum(onnx: str, vnnlib: str, timeout: float, python: str, src: str, out: Path) -> tuple[str, float]:
    """One instance as VNN-COMP runs nnenum: its own process, 2 processes inside, OPENBLAS_NUM_THREADS=1."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": src}
    answer = out / "nnenum-answer.txt"
    answer.unlink(missing_ok=True)
    start = time.perf_counter()
    try:
        proc = subprocess.run([python, "-m", "nnenum.nnenum", onnx, vnnlib, str(timeout), str(answer), "2"],
                              env=env, capture_output=True, text=True, timeout=timeout + 60)  # fmt: skip
        code = proc.returncode
    except subprocess.TimeoutExpired:
        code = None
    seconds = time.perf_counter() - start
    text = answer.read_text().strip() if answer.exists() else ""
    if code is None:
        return "timeout", seconds
    return NNENUM_RESULTS.get(text, "error" if code else "unknown"), seconds


def _summary(name: str, rows: list[list[str]]) -> str:
    results = [r[2] for r in rows]
    seconds = [float(r[3]) for r in rows]
    count = {k: results.count(k) for k in ("unsat", "sat", "timeout")}
    other = len(results) - sum(count.values())
    solved = count["unsat"] + count["sat"]
    return (f"{name:<8} instances {len(rows):>3}  solved {solved:>3}  unsat {count['unsat']:>3}  "
            f"sat {count['sat']:>3}  timeout {count['timeout']:>3}  other {other:>2}  total {sum(seconds):8.1f} s  "
            f"median {statistics.median(seconds) if seconds else 0:6.2f} s")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", type=Path, default=DEFAULT_INSTANCES)
    ap.add_argument("--out", type=Path, default=ROOT / "bench-out" / "acasxu")
    ap.add_argument("--nets", default=None, help="comma-separated networks, e.g. 1_1,3_3 (default: all)")
    ap.add_argument("--props", default=None, help="comma-separated properties, e.g. 1,2 (default: all)")
    ap.add_argument("--timeout", type=float, default=116.0)
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--nnenum-python", default="/work/venv-nnenum/bin/python")
    ap.add_argument("--nnenum-src", default="/work/nnenum-src/src")
    ap.add_argument("--no-nnenum", action="store_true")
    ap.add_argument("--no-verigan", action="store_true")
    args = ap.parse_args(argv)
    if not args.instances.exists():
        print(f"{args.instances} not found: ../shared/acasxu is needed", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    nets = None if args.nets is None else set(args.nets.split(","))
    props = None if args.props is None else set(args.props.split(","))
    instances = _subset(args.instances, nets, props, args.out)
    rows = [r for r in csv.reader(instances.read_text().splitlines()) if r]
    have_nnenum = Path(args.nnenum_python).exists() and Path(args.nnenum_src, "nnenum").exists()
    run_nnenum = have_nnenum and not args.no_nnenum
    lines = []
    if run_nnenum:
        start = time.perf_counter()
        subprocess.run([args.nnenum_python, "-c", "import nnenum.nnenum"], check=True,
                       env={**os.environ, "PYTHONPATH": args.nnenum_src})  # fmt: skip
        lines.append(f"(nnenum's start-up, inside each of its instance times: {time.perf_counter() - start:.2f} s)")
    elif not args.no_nnenum:
        lines.append(f"nnenum not run: {args.nnenum_python} or {args.nnenum_src}/nnenum not found")
    v_csv, n_csv = args.out / "verigan.csv", args.out / "nnenum.csv"
    sys.path.insert(0, str(ROOT / "src"))
    from verigan.verify.solve import Workers

    # instance by instance, verigan then nnenum: wherever the run stops, both have the same instances done
    with Workers(args.workers) as pool:
        for i, (onnx, vnnlib, *_) in enumerate(rows):
            tag = f"[{i + 1}/{len(rows)}] {Path(onnx).stem} {Path(vnnlib).stem}:"
            if not args.no_verigan and len(_read(v_csv)) <= i:
                result, seconds = _verigan(onnx, vnnlib, args.timeout, pool, args.out / "verigan-cx")
                _append(v_csv, [onnx, vnnlib, result, f"{seconds:.3f}"])
                tag += f" verigan {result} {seconds:.2f}s"
            if run_nnenum and len(_read(n_csv)) <= i:
                result, seconds = _nnenum(onnx, vnnlib, args.timeout, args.nnenum_python, args.nnenum_src, args.out)
                _append(n_csv, [onnx, vnnlib, result, f"{seconds:.3f}"])
                tag += f" nnenum {result} {seconds:.2f}s"
            print(tag, file=sys.stderr, flush=True)
    v, n = _read(v_csv), _read(n_csv) if run_nnenum else []
    if v:
        lines.append(_summary("verigan", v))
    if n:
        lines.append(_summary("nnenum", n))
    if v and n:
        solved = ("sat", "unsat")
        both = [(a, b) for a, b in zip(v, n, strict=False) if a[2] in solved and b[2] in solved]
        wrong = [(a, b) for a, b in both if a[2] != b[2]]
        lines.append(f"both solved {len(both)}; disagreements {len(wrong)}")
        for a, b in wrong:
            lines.append(f"  DISAGREEMENT {Path(a[0]).name} {Path(a[1]).name}: verigan {a[2]}, nnenum {b[2]}")
        tv = sum(float(a[3]) for a in v)
        tn = sum(float(b[3]) for b in n)
        lines.append(f"total time verigan / nnenum: {tv / tn:.2f}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
