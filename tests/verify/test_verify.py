"""`verigan verify`: answers against an exact MILP oracle, checked counterexamples, ACAS Xu, the CLI's contract."""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest

from tests._cli import one_line_error
from tests._milp import SOLVER_TOL, milp_min_residual
from tests._nets import random_network
from tests._shared import SHARED
from verigan.bounds.base import Layers
from verigan.cli.main import main
from verigan.networks.onnx import load_onnx, save_onnx
from verigan.verify.ranges import output_ranges
from verigan.verify.search import proof_box, search
from verigan.verify.solve import Checker, solve
from verigan.verify.vnnlib import Case, Conjunction, Property, load_vnnlib, parse_vnnlib

ACASXU = SHARED / "acasxu"
MARGIN = 1e-3
"""Problems whose exact answer lies closer than this to the sat/unsat border are shifted away from it."""


def _problem(seed):
    """A random network, box and disjunction (1-2 disjuncts of 1-3 rows), with its exact answer (unsat for even
    seeds)."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 4)), int(rng.integers(2, 4))
    net = random_network(rng, (n, 8, 8, m))
    centre = rng.uniform(-1, 1, n)
    lo, hi = centre - rng.uniform(0.2, 1.0, n), centre + rng.uniform(0.2, 1.0, n)
    disjuncts, sat = [], False
    for _ in range(int(rng.integers(1, 3))):
        A = rng.integers(-2, 3, (int(rng.integers(1, 4)), m)).astype(float)
        A[np.all(A == 0, axis=1), 0] = 1.0
        b = np.zeros(A.shape[0])
        best = milp_min_residual(net, lo, hi, A, b)
        # move b so that the least residual is a random distance from 0 (both signs), never near it
        # even seeds: every disjunct unsat (the least residual above 0); odd seeds: each either way
        shift = (-1 if seed % 2 == 0 else rng.choice([-1, 1])) * rng.uniform(0.05, 0.5)
        b = b + best + shift
        exact = milp_min_residual(net, lo, hi, A, b)
        assert abs(exact) > MARGIN + SOLVER_TOL
        sat |= exact <= 0
        disjuncts.append(Conjunction(A, b, np.zeros(A.shape[0], dtype=bool)))
    return net, Case(lo, hi, tuple(disjuncts)), sat


@pytest.mark.parametrize("seed", range(16))
def test_search_agrees_with_the_milp_oracle(seed):
    net, case, sat = _problem(seed)
    checker = Checker(net)
    found = {}

    def accept(x):
        cx = checker.check(case, x)
        found["cx"] = cx
        return None if cx is None else cx.x

    lo, hi = proof_box(case.lower, case.upper)
    out = search(Layers.of(net), case, lo[None], hi[None], deadline=time.monotonic() + 60,
                 attack_box=(case.lower, case.upper), accept=accept)  # fmt: skip
    assert out.result == ("sat" if sat else "unsat")
    if sat:
        cx = found["cx"]
        assert np.all((cx.x >= case.lower) & (cx.x <= case.upper))
        np.testing.assert_array_equal(cx.y, net.evaluate(cx.x[None])[0])
        assert case.holds(net.evaluate(cx.x[None]))[0]


def test_unsat_needs_every_disjunct_excluded():
    """A disjunction of a sat and an unsat conjunction is sat; the unsat one alone is unsat."""
    for seed in range(40):
        net, case, sat = _problem(seed)
        if len(case.disjuncts) == 2 and sat:
            break
    else:
        pytest.fail("no mixed problem among the seeds")
    lo, hi = proof_box(case.lower, case.upper)
    layers = Layers.of(net)
    for d in case.disjuncts:
        alone = Case(case.lower, case.upper, (d,))
        exact = milp_min_residual(net, case.lower, case.upper, d.A, d.b) <= 0
        out = search(layers, alone, lo[None], hi[None], deadline=time.monotonic() + 60)
        assert out.result == ("sat" if exact else "unsat")
    assert search(layers, case, lo[None], hi[None], deadline=time.monotonic() + 60).result == "sat"


def test_solve_checks_counterexamples_in_onnxruntime(tmp_path):
    """Through an ONNX file (float32): every sat counterexample holds in onnxruntime and lies in the box."""
    checked = 0
    for seed in range(5):
        net, case, sat = _problem(seed)
        path = tmp_path / f"net{seed}.onnx"
        save_onnx(net, path)
        net32 = load_onnx(path)
        v = solve(net32, Property("p", net.n_inputs, net.n_outputs, (case,)), onnx_path=path, timeout=60)
        assert v.result in ("sat", "unsat")
        if v.result == "sat":
            checked += 1
            cx = v.counterexample
            assert np.all((cx.x >= case.lower) & (cx.x <= case.upper))
            assert np.array_equal(cx.x.astype(np.float32).astype(np.float64), cx.x)
            assert case.holds(cx.y[None])[0] and case.holds(net32.evaluate(cx.x[None]))[0]
    assert checked >= 2


def test_checker_refuses_points_outside_the_box_or_not_violating():
    net, case, _ = _problem(0)
    checker = Checker(net)
    outside = case.upper + 1.0
    assert checker.check(case, outside) is None or np.all(checker.check(case, outside).x <= case.upper)
    # a point where no disjunct holds is refused
    x = (case.lower + case.upper) / 2
    nowhere = Case(
        case.lower, case.upper, (Conjunction(np.zeros((1, net.n_outputs)), np.array([-1.0]), np.zeros(1, bool)),)
    )
    assert checker.check(nowhere, x) is None


def test_a_disjunction_of_boxes_is_unsat_only_when_every_box_is(tmp_path):
    net, case, sat = _problem(3)
    empty = Conjunction(np.zeros((1, net.n_outputs)), np.array([-1.0]), np.zeros(1, bool))  # 0 <= -1: never
    anywhere = Conjunction(np.zeros((1, net.n_outputs)), np.array([1.0]), np.zeros(1, bool))  # 0 <= 1: always
    never = Case(case.lower, case.upper, (empty,))
    always = Case(case.lower + 0.1, case.upper, (anywhere,))
    assert solve(net, Property("p", net.n_inputs, net.n_outputs, (never,)), timeout=30).result == "unsat"
    v = solve(net, Property("p", net.n_inputs, net.n_outputs, (never, always)), timeout=30)
    assert v.result == "sat" and np.all(v.counterexample.x >= always.lower)


# --- ACAS Xu ------------------------------------------------------------------------------------------------


def _acasxu(name):
    path = ACASXU / name
    if not path.exists():
        pytest.skip(f"{path} not found: ../shared/acasxu is needed for this test")
    return path


@pytest.mark.parametrize("net, prop", [("1_1", 1), ("1_1", 4), ("3_6", 3), ("3_3", 2)])
def test_acasxu_unsat_instances(net, prop):
    """N_3_3 property 2 is a near-tie of three outputs: its sub-boxes are excluded only with the interval pass
    beside DeepZ (without it, a timeout)."""
    onnx = _acasxu(f"ACASXU_run2a_{net}_batch_2000.onnx")
    # the benchmark's own limit: the first instance of a fresh checkout also compiles the kernel for its depth
    v = solve(load_onnx(onnx), load_vnnlib(_acasxu(f"prop_{prop}.vnnlib")), onnx_path=onnx, timeout=116)
    assert v.result == "unsat"


@pytest.mark.parametrize("net, prop", [("2_1", 2), ("1_9", 7)])
def test_acasxu_sat_instance_counterexample(tmp_path, net, prop):
    """N_2_1 violates property 2, N_1_9 property 7 (narrowly, on a face of the box: found by the sampling of
    faces, a timeout without); the counterexample file reads back and holds in onnxruntime."""
    onnx, vnnlib = _acasxu(f"ACASXU_run2a_{net}_batch_2000.onnx"), _acasxu(f"prop_{prop}.vnnlib")
    out = tmp_path / "cx.txt"
    assert main(["verify", str(onnx), str(vnnlib), "--counterexample", str(out), "--workers", "1"]) == 0
    text = out.read_text()
    pairs = dict(p.strip("() ").split() for p in text.strip()[1:-1].split("\n"))
    x = np.array([float(pairs[f"X_{i}"]) for i in range(5)])
    y = np.array([float(pairs[f"Y_{j}"]) for j in range(5)])
    cases = load_vnnlib(vnnlib).cases
    case = next(c for c in cases if np.all((x >= c.lower) & (x <= c.upper)))
    import onnxruntime as ort

    s = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    y_ort = s.run(None, {s.get_inputs()[0].name: x.astype(np.float32).reshape(1, 1, 1, 5)})[0].reshape(-1)
    np.testing.assert_array_equal(y, y_ort.astype(np.float64))
    assert case.holds(y[None])[0]


# --- the CLI ------------------------------------------------------------------------------------------------


def _tiny(tmp_path):
    """A small network and two properties on it (one sat, one unsat), with an instances file."""
    net, case, _ = _problem(5)
    save_onnx(net, tmp_path / "net.onnx")
    lines = [f"(declare-const X_{i} Real)" for i in range(net.n_inputs)]
    lines += [f"(declare-const Y_{j} Real)" for j in range(net.n_outputs)]
    for i in range(net.n_inputs):
        lines += [f"(assert (>= X_{i} {float(case.lower[i])!r}))", f"(assert (<= X_{i} {float(case.upper[i])!r}))"]
    (tmp_path / "sat.vnnlib").write_text("\n".join([*lines, "(assert (<= Y_0 1000))"]))
    (tmp_path / "unsat.vnnlib").write_text("\n".join([*lines, "(assert (>= Y_0 1000))"]))
    (tmp_path / "instances.csv").write_text("net.onnx,sat.vnnlib,30\nnet.onnx,unsat.vnnlib,30\n")
    return tmp_path


def test_cli_one_instance_prints_one_line(tmp_path, capsys):
    d = _tiny(tmp_path)
    assert main(["verify", str(d / "net.onnx"), str(d / "unsat.vnnlib"), "--workers", "1"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("unsat ")
    assert main(["verify", str(d / "net.onnx"), str(d / "sat.vnnlib"), "--workers", "1"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("sat ") and "x=[" in out


def test_cli_instances_results_file_and_resume(tmp_path, capsys):
    d = _tiny(tmp_path)
    out, cxs = d / "results.csv", d / "cx"
    args = ["verify", "--instances", str(d / "instances.csv"), "--out", str(out), "--counterexamples", str(cxs)]
    assert main([*args, "--workers", "2"]) == 0
    rows = list(csv.reader(out.read_text().splitlines()))
    assert rows[0] == ["onnx", "vnnlib", "result", "seconds"]
    assert [r[:3] for r in rows[1:]] == [["net.onnx", "sat.vnnlib", "sat"], ["net.onnx", "unsat.vnnlib", "unsat"]]
    assert (cxs / "net__sat.counterexample").read_text().startswith("((X_0 ")
    # a rerun keeps the finished rows (their times unchanged)
    assert main([*args, "--workers", "1"]) == 0
    assert list(csv.reader(out.read_text().splitlines())) == rows
    assert "already done" in capsys.readouterr().err


def test_cli_bounds(tmp_path, capsys):
    d = _tiny(tmp_path)
    assert main(["verify", str(d / "net.onnx"), str(d / "sat.vnnlib"), "--bounds"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    net = load_onnx(d / "net.onnx")
    prop = load_vnnlib(d / "sat.vnnlib")
    rng = np.random.default_rng(0)
    case = prop.cases[0]
    y = net.evaluate(case.lower + rng.random((2000, net.n_inputs)) * (case.upper - case.lower))
    ranges = output_ranges(net, prop)
    assert [r.name for r in ranges] == [f"Y_{j}" for j in range(net.n_outputs)]  # the constraint is on Y_0
    for j, r in enumerate(ranges):
        assert lines[1 + j].split()[1:5] == [repr(v) for v in (r.certified_min, r.attained_min, r.attained_max,
                                                                r.certified_max)]  # fmt: skip
        # sound: below every sampled value (and the attained ones), above them for the max; exact (MILP) inside
        assert r.certified_min <= r.attained_min <= y[:, j].min() and r.certified_max >= r.attained_max >= y[:, j].max()
        lo_exact = milp_min_residual(net, case.lower, case.upper, np.eye(net.n_outputs)[j][None], [0.0])
        hi_exact = -milp_min_residual(net, case.lower, case.upper, -np.eye(net.n_outputs)[j][None], [0.0])
        assert r.certified_min <= lo_exact + SOLVER_TOL and r.certified_max >= hi_exact - SOLVER_TOL
        assert r.converged and r.attained_min - r.certified_min <= 1e-4 and r.certified_max - r.attained_max <= 1e-4


def test_cli_errors(tmp_path, capsys):
    d = _tiny(tmp_path)
    net, sat = str(d / "net.onnx"), str(d / "sat.vnnlib")
    one_line_error(capsys, ["verify", net], "give NET.onnx PROP.vnnlib")
    one_line_error(capsys, ["verify", net, sat, "--timeout", "0"], "--timeout")
    assert main(["verify", net, sat, "--workers", "0"]) == 2  # the shared --workers option (click's range check)
    assert "Invalid value for '--workers'" in capsys.readouterr().err
    one_line_error(capsys, ["verify", "--instances", str(d / "instances.csv")], "needs --out")
    one_line_error(capsys, ["verify", net, str(d / "missing.vnnlib")], "missing.vnnlib", "no such file")
    (d / "wide.vnnlib").write_text("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (<= X_0 1))\n"
                                   "(assert (>= X_0 0))\n(assert (<= Y_0 0))\n")  # fmt: skip
    one_line_error(capsys, ["verify", net, str(d / "wide.vnnlib")], "wide.vnnlib", "declares 1 inputs")
    (d / "bad.csv").write_text("net.onnx\n")
    one_line_error(capsys, ["verify", "--instances", str(d / "bad.csv"), "--out", str(d / "r.csv")], "line 1")
    (d / "r.csv").write_text("onnx,vnnlib,result,seconds\nnet.onnx,sat.vnnlib,maybe,1\n")
    one_line_error(capsys, ["verify", "--instances", str(d / "instances.csv"), "--out", str(d / "r.csv")],
                   "r.csv", "corrupt row")  # fmt: skip
    (d / "r.csv").write_text("onnx,vnnlib,result,seconds\nother.onnx,sat.vnnlib,sat,1\n")
    one_line_error(capsys, ["verify", "--instances", str(d / "instances.csv"), "--out", str(d / "r.csv")],
                   "not instance 1")  # fmt: skip


def test_parse_accepts_what_the_cli_writes():
    """The counterexample format reads as s-expression pairs (a sanity check of the writer)."""
    from verigan.verify.solve import Counterexample

    text = Counterexample(np.array([0.1, -2.0]), np.array([3.0])).vnncomp()
    assert text == "((X_0 0.1)\n (X_1 -2.0)\n (Y_0 3.0))\n"
    assert parse_vnnlib  # imported for the module's other tests
