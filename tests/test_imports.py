"""The import graph of ``src/verigan``: no cycle among its modules, and every import follows the stage order of
STYLE.md §1 ("package | may import from verigan"), read from the source with `ast` (absolute and relative
imports, at module level or inside functions, so a lazy import cannot hide a cycle)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

HELPERS: dict[str, frozenset[str]] = {
    # Every package may use these. `_errors` and `_typing` import nothing from verigan (STYLE.md); `_parallel`,
    # not in STYLE.md's table, only those two.
    "_errors": frozenset(),
    "_typing": frozenset(),
    "_parallel": frozenset({"_errors", "_typing"}),
}

STAGES = (
    "observations",
    "networks",
    "learning",
    "bounds",
    "optimize",
    "verify",
    "reach",
    "recall",
    "simulate",
    "report",
)

MAY_IMPORT: dict[str, frozenset[str]] = {
    # STYLE.md §1, row by row: the stages a package may import besides itself and the helpers.
    "observations": frozenset(),
    "networks": frozenset(),
    "learning": frozenset({"observations"}),
    "bounds": frozenset({"networks"}),
    "optimize": frozenset({"bounds", "networks"}),
    "verify": frozenset({"networks", "bounds", "optimize"}),  # the general verifier (issue 21)
    "reach": frozenset({"networks", "optimize"}),  # optimize not from the array modules (ARRAY_MODULES)
    "recall": frozenset({"optimize", "networks", "observations"}),
    "simulate": frozenset({"reach", "networks", "observations"}),  # of reach, the dynamics only (ONLY)
    "report": frozenset({"reach", "recall", "simulate"}),
    "pipeline": frozenset(STAGES),
    "cli": frozenset({"pipeline", "report", "verify"}),
    # the top-level `__init__.py` re-exports the small public API (STYLE.md §1, the house)
    "verigan": frozenset({"networks"}),
}

DEVIATIONS: dict[str, dict[str, str]] = {
    # Where today's code imports more than STYLE.md's table allows, each with its reason; to be removed
    # from the code (or written into STYLE.md), not widened silently.
    "learning": {"networks": "a trained torch model becomes a `Network` (controller.py, distillation.py)"},
    "recall": {"bounds": "distance.py bounds the generator with the domains itself (enclosures, projections)"},
    "cli": {
        stage: "the commands still call the stages directly (issue 19: thin adapters over the pipeline)"
        for stage in ("observations", "networks", "learning", "bounds", "optimize", "reach", "recall", "simulate")
    }
    | {"verigan": "`verigan train` records `verigan.__version__`"},
}

ONLY: dict[tuple[str, str], frozenset[str]] = {
    # STYLE.md: simulate imports `reach.dynamics`, not the rest of reach.
    ("simulate", "reach"): frozenset({"verigan.reach.dynamics"}),
}

ARRAY_MODULES = frozenset(f"verigan.reach.{name}" for name in ("cells", "dynamics", "successors", "p1", "p2"))
"""STYLE.md: "p1/p2 take arrays of control bounds": these reach modules import no other stage (the search,
`optimize`, is called from `refine.py` and the other reach modules)."""


def modules(src: Path) -> dict[str, tuple[Path, bool]]:
    """Every module under ``src/verigan``: dotted name -> (file, whether it is a package's ``__init__``)."""
    found = {}
    for path in sorted((src / "verigan").rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        package = parts[-1] == "__init__"
        found[".".join(parts[:-1] if package else parts)] = (path, package)
    return found


def import_graph(src: Path) -> dict[str, set[str]]:
    """Module -> the verigan modules it imports. ``from P import n`` is an import of ``P.n`` where that is a
    module, else of ``P``; a package's ``__init__`` run implicitly on the way to a submodule is not an edge."""
    known = modules(src)
    graph: dict[str, set[str]] = {}
    for name, (path, package) in known.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    here = name.split(".") if package else name.split(".")[:-1]
                    if node.level - 1 >= len(here):
                        raise AssertionError(f"{path}:{node.lineno}: relative import beyond the top package")
                    parent = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    parent = node.module or ""
                for alias in node.names:
                    targets.add(f"{parent}.{alias.name}" if f"{parent}.{alias.name}" in known else parent)
        targets = {t for t in targets if t.split(".")[0] == "verigan"}
        unknown = targets - known.keys()
        assert not unknown, f"{path} imports {sorted(unknown)}, which are not modules of verigan"
        graph[name] = targets - {name}
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles of the graph, each as its path ``a -> ... -> a`` (at least one per strongly connected part)."""
    state: dict[str, int] = {}
    path: list[str] = []
    cycles = []

    def visit(node):
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append([*path[path.index(nxt) :], nxt])
            elif nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return cycles


def stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "verigan"


def against_order(graph: dict[str, set[str]]) -> list[str]:
    """Each import that the table (with its recorded deviations and finer rules) does not allow."""
    wrong = []
    for source, targets in sorted(graph.items()):
        here = stage(source)
        if here not in MAY_IMPORT and here not in HELPERS:
            wrong.append(f"{source}: package {here!r} is not in the stage table")
            continue
        for target in sorted(targets):
            there = stage(target)
            if there == here:
                continue
            if here in HELPERS:
                if there not in HELPERS[here]:
                    wrong.append(f"{source} -> {target}: {here} may not import {there}")
            elif there in HELPERS:
                continue
            elif there not in MAY_IMPORT[here] | DEVIATIONS.get(here, {}).keys():
                wrong.append(f"{source} -> {target}: {here} may not import {there}")
            elif (here, there) in ONLY and target not in ONLY[here, there]:
                wrong.append(f"{source} -> {target}: of {there}, {here} may import {sorted(ONLY[here, there])} only")
            elif source in ARRAY_MODULES:
                wrong.append(f"{source} -> {target}: reach's array modules import no other stage")
    return wrong


def test_the_table_is_one_order():
    """The table itself has no cycle (so it is an order of the stages) and names only real packages."""
    allowed = {p: set(MAY_IMPORT[p]) | DEVIATIONS.get(p, {}).keys() for p in MAY_IMPORT}
    allowed |= {helper: set(row) for helper, row in HELPERS.items()}
    assert find_cycles(allowed) == []
    assert all(stage(m) in MAY_IMPORT or stage(m) in HELPERS for m in modules(SRC))
    assert not any("pipeline" in row or "cli" in row for p, row in allowed.items() if p != "cli")


def test_the_graph_is_read_in_full():
    """The walk sees the real imports, lazy ones included (a walker that saw nothing would pass vacuously)."""
    graph = import_graph(SRC)
    assert len(graph) > 40
    assert "verigan.bounds.linear" in graph["verigan.optimize.bab"]
    assert "verigan.bounds.zonotope" in graph["verigan.recall.distance"]  # imported inside a function
    assert "verigan.bounds.linear" in graph["verigan.bounds.output"]


def test_no_import_cycle():
    cycles = find_cycles(import_graph(SRC))
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_imports_follow_the_stage_order():
    wrong = against_order(import_graph(SRC))
    assert not wrong, "imports against STYLE.md §1:\n" + "\n".join(wrong)


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / "verigan" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_every_form_of_import_is_an_edge(tmp_path):
    src = _package(
        tmp_path,
        {
            "__init__.py": "",
            "_errors.py": "",
            "bounds/__init__.py": "from .base import A as A\n",
            "bounds/base.py": "def f():\n    from verigan.bounds import linear\n",
            "bounds/linear.py": "from . import base\nfrom .. import _errors\n",
            "optimize/__init__.py": "",
            "optimize/bab.py": "import verigan.bounds.linear as lin\nfrom verigan.bounds.base import f\n",
            "reach/__init__.py": "",
            "reach/p1.py": "def g():\n    from ..optimize import bab\n",
        },
    )
    graph = import_graph(src)
    assert graph["verigan.bounds"] == {"verigan.bounds.base"}
    assert graph["verigan.bounds.base"] == {"verigan.bounds.linear"}
    assert graph["verigan.bounds.linear"] == {"verigan.bounds.base", "verigan._errors"}
    assert graph["verigan.optimize.bab"] == {"verigan.bounds.linear", "verigan.bounds.base"}
    assert graph["verigan.reach.p1"] == {"verigan.optimize.bab"}
    assert find_cycles(graph) == [["verigan.bounds.base", "verigan.bounds.linear", "verigan.bounds.base"]]
    assert against_order(graph) == [
        "verigan.reach.p1 -> verigan.optimize.bab: reach's array modules import no other stage"
    ]


@pytest.mark.parametrize(
    ("source", "text", "message"),
    [
        ("bounds/box.py", "from verigan.optimize import bab\n", "bounds may not import optimize"),
        ("networks/net.py", "def f():\n    import verigan.pipeline.run\n", "networks may not import pipeline"),
        ("simulate/loop.py", "from verigan.reach import p1\n", "simulate may import ['verigan.reach.dynamics']"),
        ("_typing.py", "from verigan._errors import E\n", "_typing may not import _errors"),
        ("_parallel.py", "from verigan.optimize import bab\n", "_parallel may not import optimize"),
        ("extra/x.py", "", "package 'extra' is not in the stage table"),
    ],
)
def test_an_import_against_the_order_fails(tmp_path, source, text, message):
    files = {"__init__.py": "", "_errors.py": "", "optimize/bab.py": "", "pipeline/run.py": "", source: text}
    files |= {"reach/p1.py": "", "reach/dynamics.py": ""}
    wrong = against_order(import_graph(_package(tmp_path, files)))
    assert len(wrong) == 1 and message in wrong[0]


def test_an_import_of_a_missing_module_fails(tmp_path):
    src = _package(tmp_path, {"__init__.py": "", "bounds/base.py": "from verigan.bounds.nothing import x\n"})
    with pytest.raises(AssertionError, match="not modules of verigan"):
        import_graph(src)
