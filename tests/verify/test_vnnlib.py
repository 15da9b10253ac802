"""VNN-LIB reading: the formats VNN-COMP writes, the ten ACAS Xu properties, and one error line per malformed file."""

from __future__ import annotations

import numpy as np
import pytest

from tests._shared import SHARED
from verigan._errors import InputError
from verigan.verify.vnnlib import load_vnnlib, parse_vnnlib

ACASXU = SHARED / "acasxu"

DECLARE = "".join(f"(declare-const X_{i} Real)\n" for i in range(2)) + "".join(
    f"(declare-const Y_{j} Real)\n" for j in range(3)
)
BOX = "(assert (<= X_0 1))\n(assert (>= X_0 -1))\n(assert (<= X_1 0.5))\n(assert (>= X_1 0))\n"


def test_bounds_and_a_conjunction():
    p = parse_vnnlib(DECLARE + BOX + "(assert (<= Y_0 Y_1))\n(assert (>= Y_2 3.5))\n; a comment\n")
    assert (p.n_inputs, p.n_outputs, len(p.cases)) == (2, 3, 1)
    case = p.cases[0]
    np.testing.assert_array_equal(case.lower, [-1, 0])
    np.testing.assert_array_equal(case.upper, [1, 0.5])
    (conj,) = case.disjuncts
    np.testing.assert_array_equal(conj.A, [[1, -1, 0], [0, 0, -1]])
    np.testing.assert_array_equal(conj.b, [0, -3.5])
    assert conj.holds(np.array([[0.0, 1.0, 4.0], [2.0, 1.0, 4.0]])).tolist() == [True, False]


def test_disjunction_of_conjunctions_and_linear_forms():
    text = DECLARE + BOX + "(assert (or (and (<= Y_0 Y_1) (<= Y_0 Y_2)) (and (<= (+ Y_1 (* 2 Y_2)) (- 1)))))\n"
    (case,) = parse_vnnlib(text).cases
    a, b = case.disjuncts
    np.testing.assert_array_equal(a.A, [[1, -1, 0], [1, 0, -1]])
    np.testing.assert_array_equal(b.A, [[0, 1, 2]])
    np.testing.assert_array_equal(b.b, [-1])
    assert case.holds(np.array([[5.0, 0.0, -1.0]])).tolist() == [True]  # the second disjunct only


def test_reversed_and_strict_comparisons():
    text = DECLARE + "(assert (>= 1 X_0))\n(assert (<= -1 X_0))\n(assert (< X_1 2))\n(assert (> X_1 0))\n"
    (case,) = parse_vnnlib(text + "(assert (> Y_0 0))\n").cases
    np.testing.assert_array_equal(case.lower, [-1, 0])
    np.testing.assert_array_equal(case.upper, [1, 2])
    (conj,) = case.disjuncts
    assert conj.strict.tolist() == [True]
    assert conj.holds(np.array([[0.0, 0, 0], [1e-9, 0, 0]])).tolist() == [False, True]


def test_disjunction_of_input_boxes():
    boxes = (
        "(assert (or (and (<= X_0 0) (>= X_0 -1) (<= X_1 1) (>= X_1 0))\n"
        "            (and (<= X_0 1) (>= X_0 0.5) (<= X_1 1) (>= X_1 0))))\n"
    )
    p = parse_vnnlib(DECLARE + boxes + "(assert (or (and (<= Y_0 0)) (and (<= Y_1 0))))\n")
    assert len(p.cases) == 2
    assert [c.lower.tolist() for c in p.cases] == [[-1, 0], [0.5, 0]]
    assert all(len(c.disjuncts) == 2 for c in p.cases)


@pytest.mark.parametrize("k", range(1, 11))
def test_acasxu_properties(k):
    path = ACASXU / f"prop_{k}.vnnlib"
    if not path.exists():
        pytest.skip(f"{path} not found: ../shared/acasxu is needed for this test")
    p = load_vnnlib(path)
    assert (p.n_inputs, p.n_outputs) == (5, 5)
    assert len(p.cases) == (2 if k == 6 else 1)
    shapes = {1: [(1, 1)], 2: [(4, 1)], 3: [(4, 1)], 4: [(4, 1)], 7: [(3, 2)], 8: [(2, 3)]}
    got = [(d.A.shape[0], len(c.disjuncts)) for c in p.cases for d in c.disjuncts[:1]]
    assert got[0] == shapes.get(k, [(1, 4)])[0]
    for case in p.cases:
        assert np.all(case.lower <= case.upper)
        assert np.all(np.abs(case.lower) <= 0.75) and np.all(np.abs(case.upper) <= 0.75)
    if k == 1:
        np.testing.assert_array_equal(p.cases[0].disjuncts[0].b, [-3.991125645861615])


MALFORMED = [
    ("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (<= X_0 1)\n", "line 3", "never closed"),
    (DECLARE + BOX + "(assert (<= Y_0 Y_1)))\n", "line 10", "unbalanced"),
    (DECLARE + BOX + "(assert (= Y_0 Y_1))\n", "line 10", "unsupported operator '='"),
    (DECLARE + BOX + "(assert (<= Y_0 X_0))\n", "line 10", "mixes inputs and outputs"),
    (DECLARE + BOX + "(assert (<= X_0 X_1))\n", "line 10", "bound one variable by a number"),
    (DECLARE + BOX + "(assert (<= Y_0 Z_1))\n", "line 10", "unknown symbol 'Z_1'"),
    (DECLARE + BOX + "(assert (<= Y_0 Y_7))\n", "line 10", "Y_7 is used but not declared"),
    (DECLARE + BOX + "(assert (<= (* Y_0 Y_1) 0))\n", "line 10", "not linear"),
    (DECLARE + BOX + "(check-sat)\n", "line 10", "unsupported command 'check-sat'"),
    (DECLARE + "(assert (<= X_0 1))\n(assert (<= Y_0 0))\n", "line 6", "X_0 has no lower bound"),
    (DECLARE + BOX + "(declare-const X_0 Real)\n", "line 10", "declared twice"),
    ("(declare-const X_0 Int)\n", "line 1", "only Real"),
    ("(declare-const X_1 Real)\n(declare-const Y_0 Real)\n(assert (<= Y_0 0))\n", "line 1", "X_0 is not declared"),
    (DECLARE, "line 1", "no assertions"),
    (DECLARE + BOX + "(assert (<= Y_0 1 2))\n", "line 10", "takes two operands"),
    (
        DECLARE + "(assert (<= X_0 0))\n(assert (>= X_0 1))\n(assert (<= X_1 0))\n(assert (>= X_1 0))\n"
        "(assert (<= Y_0 0))\n",
        "line 1",
        "the input set is empty",
    ),
    (DECLARE + BOX + "(assert (<= Y_0 1e999))\n", "line 10", "out of range"),
]


@pytest.mark.parametrize("text, line, problem", MALFORMED)
def test_malformed_files_name_the_file_and_line(tmp_path, text, line, problem):
    path = tmp_path / "bad.vnnlib"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        load_vnnlib(path)
    message = str(e.value)
    assert message.startswith(f"{path}: {line}"), message
    assert problem in message, message
    assert "\n" not in message


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_vnnlib(tmp_path / "missing.vnnlib")
    (tmp_path / "bin.vnnlib").write_bytes(b"\xff\xfe\x00(")
    with pytest.raises(InputError, match="bin.vnnlib: cannot read as VNN-LIB text"):
        load_vnnlib(tmp_path / "bin.vnnlib")
