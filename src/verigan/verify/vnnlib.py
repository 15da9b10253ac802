"""Read VNN-LIB properties (the SMT-LIB subset of VNN-COMP) into input boxes and output constraints.

A property states the *violation*: it is ``sat`` when some input ``X`` in its input set makes the network's
output ``Y`` satisfy the output constraints. Accepted, as VNN-COMP writes them:

* ``(declare-const X_i Real)`` and ``(declare-const Y_j Real)``, indices ``0..n-1`` without gaps;
* ``(assert ATOM)``, ``(assert (and ...))``, ``(assert (or (and ...) ...))``, nested freely;
* atoms ``(<= L R)``, ``(>= L R)``, ``(< L R)``, ``(> L R)``: on inputs, a bound of one variable by a number
  (``(<= X_0 0.5)``, ``(>= 0.5 X_0)``); on outputs, any linear form of the ``Y_j`` and numbers built with
  ``+``, ``-`` and ``*`` by a number (``(<= Y_0 Y_1)``, ``(>= Y_0 3.99)``, ``(<= (+ Y_0 (* 2 Y_1)) 1)``).

The assertions are brought to a disjunction of terms; the terms are grouped by their input box (`Case`), so a
property is a disjunction of boxes, each with a disjunction of conjunctions of output constraints
``a . Y <= b`` (`Conjunction`). Anything else (other commands or sorts, ``=``, constraints that mix inputs and
outputs, linear input constraints, an unbounded input) is refused with an `InputError` naming the file and line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verigan._errors import InputError, read_text
from verigan._typing import Array

MAX_TERMS = 100_000
"""Largest disjunction the assertions may expand to (a guard against an exponential product of ``or``s)."""

_NAME = re.compile(r"^([XY])_(\d+)$")
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*([eE][+-]?\d+)?|\.\d+([eE][+-]?\d+)?)$")
_COMPARISONS = ("<=", ">=", "<", ">")


@dataclass(frozen=True)
class Conjunction:
    """Output constraints ``A @ y <= b`` (row ``i`` strict, ``<``, where ``strict[i]``), all of which hold."""

    A: Array  # (k, n_outputs)
    b: Array  # (k,)
    strict: Array  # (k,) bool

    def residual(self, y: Array) -> Array:
        """``max_i (A_i . y - b_i)`` per output row ``y`` ``(P, m)``: <= 0 (< 0 on strict rows) where all hold."""
        if self.A.shape[0] == 0:
            return np.full(y.shape[0], -np.inf)
        return (y @ self.A.T - self.b).max(axis=1)

    def holds(self, y: Array) -> np.ndarray:
        """Whether every constraint holds at each output row ``y`` ``(P, m)`` (evaluated in float64)."""
        if self.A.shape[0] == 0:
            return np.ones(y.shape[0], dtype=bool)
        r = y @ self.A.T - self.b
        return np.all(np.where(self.strict, r < 0, r <= 0), axis=1)


@dataclass(frozen=True)
class Case:
    """One input box ``[lower, upper]`` and the disjunction of conjunctions that violates the property there."""

    lower: Array
    upper: Array
    disjuncts: tuple[Conjunction, ...]

    def holds(self, y: Array) -> np.ndarray:
        """Whether some disjunct holds at each output row ``y``."""
        return np.any([d.holds(y) for d in self.disjuncts], axis=0)


@dataclass(frozen=True)
class Property:
    """A VNN-LIB property: violated (``sat``) when some case's box holds an input whose output satisfies one of
    that case's disjuncts."""

    path: str
    n_inputs: int
    n_outputs: int
    cases: tuple[Case, ...]


@dataclass(frozen=True)
class _Node:
    value: str | list[_Node]  # str for atoms, list of _Node for lists
    line: int


class _Reader:
    def __init__(self, path: str, text: str):
        self.path = path
        self.text = text
        self.declared: dict[str, int] = {}  # name -> line

    def error(self, line: int, problem: str) -> InputError:
        return InputError(f"{self.path}: line {line}: {problem}")

    # --- s-expressions ------------------------------------------------------------------------------------

    def parse(self) -> list[_Node]:
        stack: list[tuple[list[_Node], int]] = []
        top: list[_Node] = []
        for line_no, line in enumerate(self.text.splitlines(), start=1):
            line = line.split(";", 1)[0]
            for token in re.findall(r"\(|\)|[^\s()]+", line):
                if token == "(":
                    stack.append(([], line_no))
                elif token == ")":
                    if not stack:
                        raise self.error(line_no, "unbalanced ')'")
                    items, start = stack.pop()
                    node = _Node(items, start)
                    (stack[-1][0] if stack else top).append(node)
                else:
                    if not stack:
                        raise self.error(line_no, f"{token!r} outside of any command")
                    stack[-1][0].append(_Node(token, line_no))
        if stack:
            raise self.error(stack[-1][1], "'(' is never closed")
        return top

    # --- commands ------------------------------------------------------------------------------------------

    def read(self) -> Property:
        commands = self.parse()
        asserts = []
        for node in commands:
            items = node.value
            assert isinstance(items, list)  # parse refuses an atom outside of any command
            if not items or not isinstance(items[0].value, str):
                raise self.error(node.line, "expected a command such as (declare-const ...) or (assert ...)")
            head = items[0].value
            if head == "declare-const":
                self.declare(node)
            elif head == "assert":
                if len(items) != 2:
                    raise self.error(node.line, f"assert takes one formula, got {len(items) - 1}")
                asserts.append(items[1])
            else:
                raise self.error(node.line, f"unsupported command {head!r} (only declare-const and assert)")
        n_in, n_out = self.dimensions()
        if not asserts:
            raise self.error(1, "no assertions")
        terms: list[list[tuple[str, object, int]]] = [[]]
        for formula in asserts:
            terms = self.product(terms, self.dnf(formula), formula.line)
        return self.cases(terms, n_in, n_out)

    def declare(self, node: _Node) -> None:
        items = node.value
        assert isinstance(items, list)  # a command, as read() checked
        if len(items) != 3 or not all(isinstance(i.value, str) for i in items[1:]):
            raise self.error(node.line, "expected (declare-const NAME Real)")
        name, sort = items[1].value, items[2].value
        assert isinstance(name, str)  # checked just above
        if sort != "Real":
            raise self.error(node.line, f"{name} has sort {sort!r}; only Real is supported")
        if not _NAME.match(name):
            raise self.error(node.line, f"variable {name!r}: only inputs X_i and outputs Y_j are supported")
        if name in self.declared:
            raise self.error(node.line, f"{name} is declared twice (first on line {self.declared[name]})")
        self.declared[name] = node.line

    def dimensions(self) -> tuple[int, int]:
        sizes = []
        for kind in "XY":
            idx = sorted(int(n[2:]) for n in self.declared if n[0] == kind)  # declare() admits only _NAME
            if not idx:
                raise self.error(1, f"no {kind}_i variables declared")
            if idx != list(range(len(idx))):
                missing = min(set(range(idx[-1] + 1)) - set(idx))
                raise self.error(1, f"{kind}_{missing} is not declared (indices must run 0..n-1)")
            sizes.append(len(idx))
        return sizes[0], sizes[1]

    # --- formulas to a disjunction of terms --------------------------------------------------------------

    def product(self, left: list, right: list, line: int) -> list:
        if len(left) * len(right) > MAX_TERMS:
            raise self.error(line, f"the assertions expand to more than {MAX_TERMS} disjuncts")
        return [a + b for a in left for b in right]

    def dnf(self, node: _Node) -> list[list]:
        """The formula as a list of terms, each a list of atoms ``(kind, data, line)``."""
        if isinstance(node.value, str):
            raise self.error(node.line, f"expected a constraint, got {node.value!r}")
        items = node.value
        if not items or not isinstance(items[0].value, str):
            raise self.error(node.line, "expected (and ...), (or ...) or a comparison")
        head = items[0].value
        if head == "and":
            terms: list[list] = [[]]
            for sub in items[1:]:
                terms = self.product(terms, self.dnf(sub), sub.line)
            return terms
        if head == "or":
            if len(items) < 2:
                raise self.error(node.line, "(or) with no operands")
            terms = []
            for sub in items[1:]:
                terms.extend(self.dnf(sub))
                if len(terms) > MAX_TERMS:
                    raise self.error(node.line, f"the assertions expand to more than {MAX_TERMS} disjuncts")
            return terms
        if head in _COMPARISONS:
            return [[self.atom(node)]]
        raise self.error(node.line, f"unsupported operator {head!r} (only and, or, <=, >=, <, >)")

    def atom(self, node: _Node):
        items = node.value
        assert isinstance(items, list)  # a comparison, as dnf() checked
        op = items[0].value
        if len(items) != 3:
            raise self.error(node.line, f"({op} ...) takes two operands, got {len(items) - 1}")
        left, right = self.linear(items[1]), self.linear(items[2])
        if op in (">=", ">"):
            left, right = right, left
        strict = op in ("<", ">")
        # left <= right  <=>  left - right <= 0
        form = dict(left)
        for k, v in right.items():
            form[k] = form.get(k, 0.0) - v
        const = form.pop("", 0.0)
        form = {k: v for k, v in form.items() if v != 0}
        kinds = {k[0] for k in form}
        if kinds == {"X", "Y"}:
            raise self.error(node.line, "a constraint mixes inputs and outputs; not supported")
        if not form:
            raise self.error(node.line, "a constraint without variables")
        if kinds == {"X"}:
            return ("X", self.input_bound(items, op, strict), node.line)
        return ("Y", (form, -const, strict), node.line)

    def input_bound(self, items, op, strict):
        """``(name, is_upper, value)`` from ``(op X_i number)`` or ``(op number X_i)`` (read exactly)."""
        a, b = items[1], items[2]
        line = items[0].line
        if isinstance(a.value, str) and _NAME.match(a.value) and isinstance(b.value, str) and _NUMBER.match(b.value):
            name, value, upper = a.value, float(b.value), op in ("<=", "<")
        elif isinstance(b.value, str) and _NAME.match(b.value) and isinstance(a.value, str) and _NUMBER.match(a.value):
            name, value, upper = b.value, float(a.value), op in (">=", ">")
        else:
            raise self.error(line, "an input constraint must bound one variable by a number, e.g. (<= X_0 0.5)")
        return name, upper, value, strict

    def linear(self, node: _Node) -> dict[str, float]:
        """A linear form ``{name: coefficient, "": constant}``."""
        if isinstance(node.value, str):
            token = node.value
            if _NUMBER.match(token):
                value = float(token)
                if not np.isfinite(value):
                    raise self.error(node.line, f"number {token} is out of range")
                return {"": value}
            if _NAME.match(token):
                if token not in self.declared:
                    raise self.error(node.line, f"{token} is used but not declared")
                return {token: 1.0}
            raise self.error(node.line, f"unknown symbol {token!r}")
        items = node.value
        if not items or not isinstance(items[0].value, str):
            raise self.error(node.line, "expected a linear expression")
        op, args = items[0].value, [self.linear(i) for i in items[1:]]
        if op == "+" and args:
            out: dict[str, float] = {}
            for a in args:
                for k, v in a.items():
                    out[k] = out.get(k, 0.0) + v
            return out
        if op == "-" and args:
            if len(args) == 1:
                return {k: -v for k, v in args[0].items()}
            out = dict(args[0])
            for a in args[1:]:
                for k, v in a.items():
                    out[k] = out.get(k, 0.0) - v
            return out
        if op == "*" and len(args) == 2:
            (c, e) = args if set(args[0]) <= {""} else args[::-1]
            if not set(c) <= {""}:
                raise self.error(node.line, "a product of two variables is not linear")
            factor = c.get("", 0.0)
            return {k: factor * v for k, v in e.items()}
        raise self.error(node.line, f"unsupported expression ({op} ...) (only +, - and * by a number)")

    # --- terms to cases -----------------------------------------------------------------------------------

    def cases(self, terms, n_in: int, n_out: int) -> Property:
        groups: dict[bytes, tuple[Array, Array, list]] = {}
        for term in terms:
            lo, hi = np.full(n_in, -np.inf), np.full(n_in, np.inf)
            rows, bs, strict = [], [], []
            for kind, data, _line in term:
                if kind == "X":
                    name, upper, value, _ = data  # a strict bound is treated as its closure (sound for unsat)
                    i = int(name[2:])
                    if upper:
                        hi[i] = min(hi[i], value)
                    else:
                        lo[i] = max(lo[i], value)
                else:
                    form, b, s = data
                    a = np.zeros(n_out)
                    for name, v in form.items():
                        a[int(name[2:])] = v
                    rows.append(a)
                    bs.append(b)
                    strict.append(s)
            bad = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
            if bad.size:
                i = int(bad[0])
                side = "lower" if not np.isfinite(lo[i]) else "upper"
                line = term[0][2] if term else 1
                raise self.error(line, f"X_{i} has no {side} bound (the input set must be a box)")
            if np.any(lo > hi):
                continue  # an empty box: this term holds nowhere
            conj = Conjunction(
                np.array(rows, dtype=np.float64).reshape(len(rows), n_out),
                np.array(bs, dtype=np.float64),
                np.array(strict, dtype=bool),
            )
            key = lo.tobytes() + hi.tobytes()
            groups.setdefault(key, (lo, hi, []))[2].append(conj)
        if not groups:
            raise self.error(1, "the input set is empty (every box has a lower bound above its upper bound)")
        cases = tuple(Case(lo, hi, tuple(d)) for lo, hi, d in groups.values())
        return Property(self.path, n_in, n_out, cases)


def parse_vnnlib(text: str, path: str = "<string>") -> Property:
    """Parse VNN-LIB ``text``; ``path`` names it in errors."""
    return _Reader(path, text).read()


def load_vnnlib(path) -> Property:
    """Read a ``.vnnlib`` file (see the module docstring for what is accepted)."""
    path = Path(path)
    return parse_vnnlib(read_text(path, "VNN-LIB text"), str(path))
