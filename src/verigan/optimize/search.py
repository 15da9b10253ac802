"""`Search`: how hard branch and bound tries for each bound, one frozen object validated once.

Every route that bounds (`verigan.optimize.maximize`, `control_bounds`, the pipeline's `Settings`, refinement,
the CLI) takes a `Search` whole, so a setting given at the edge reaches the engine and none falls back to a
default on the way. The allowed values are declared once, as data (`RULES`); a bad value raises `SearchError`,
which names the field, and each edge words it for its own input (``--tol 0``, ``settings.tol = 0``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from verigan._errors import InputError
from verigan.bounds.linear import ALPHA_STEPS

BRANCHING = ("mixed", "attribution", "sensitivity", "widest")
"""Branching rules; the first is the default."""

SPLITS_PER_ROUND = 4
"""Sub-boxes each problem bisects per round by default: fewer rounds than pure best-first (1), and calls whose
sub-boxes share more dead neurons, for a few more splits; measured the fastest of 1, 2, 4 and 8 on the published
network (bench/README.md)."""


@dataclass(frozen=True)
class Search:
    """Branch-and-bound settings of every bound (`verigan.optimize.maximize` describes each in full).

    Attributes:
        tol: absolute gap at which a bound's search is converged (the paper: 1e-4).
        max_splits: bisections per bound (the paper: 1000).
        branching: the rule choosing the input to bisect (`BRANCHING`).
        alpha_steps: α-CROWN steps on the backward pass's lower slopes per sub-box (0: CROWN's).
        batch_size: sub-boxes per bound call (does not change the results).
        max_active: problems in flight at once.
        splits_per_round: sub-boxes each problem bisects per round (None: fill the batch).
    """

    tol: float = 1e-4
    max_splits: int = 1000
    branching: str = BRANCHING[0]
    alpha_steps: int = ALPHA_STEPS
    batch_size: int = 128
    max_active: int = 1024
    splits_per_round: int | None = SPLITS_PER_ROUND

    def __post_init__(self) -> None:
        for name, (ok, what) in RULES.items():
            value = getattr(self, name)
            if not ok(value):
                raise SearchError(name, value, what)

    def key_fields(self, default: Search | None = None, always: tuple[str, ...] | None = None) -> dict[str, Any]:
        """The fields that name stored results: those keyed since stores had keys (``always``, by default the
        control bounds'), and the others only when not at their ``default`` (by default `Search()`), so that
        stores written before they were settable stay valid."""
        default, always = default or Search(), _KEYED_BEFORE if always is None else always
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name in always or getattr(self, f.name) != getattr(default, f.name)
        }

    def replace(self, **changes: Any) -> Search:
        """This search with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes) if changes else self


_KEYED_BEFORE = ("tol", "max_splits", "branching", "alpha_steps", "batch_size")


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _at_least(n: int) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: _integer(v) and v >= n), f"must be at least {n}"


RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "tol": (lambda v: isinstance(v, int | float) and 0 < v < math.inf, "must be positive and finite"),
    "max_splits": _at_least(0),
    "branching": (lambda v: v in BRANCHING, f"must be one of {', '.join(BRANCHING)}"),
    "alpha_steps": _at_least(0),
    "batch_size": _at_least(2),
    "max_active": _at_least(1),
    "splits_per_round": (lambda v: v is None or _at_least(1)[0](v), "must be at least 1"),
}
"""The allowed values of each `Search` field: (test, what the value must be)."""


class SearchError(InputError):
    """A `Search` field out of its range (`RULES`): ``field``, ``value`` and ``what`` it must be."""

    def __init__(self, field: str, value: Any, what: str):
        super().__init__(f"search setting {field} = {value!r}: {what}")
        self.field, self.value, self.what = field, value, what


def search_of(search: Search | None, overrides: dict[str, Any]) -> Search:
    """``search`` (default: `Search()`) with keyword ``overrides`` of its fields: the engine's entry points take
    a whole `Search` and, for convenience, single fields by name."""
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(Search)})
    if unknown:
        raise TypeError(f"unknown search setting {unknown[0]!r}")
    return (search or Search()).replace(**overrides)
