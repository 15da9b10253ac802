"""`verigan run` with ``[reach] method``: the method that gave the guarantees in summary and report, the paper's
verdicts beside it, sets only ever inside the paper's, and the TOML refusals."""

from __future__ import annotations

import json

import pytest

from tests.pipeline._fixtures import write_problem
from verigan._errors import ProblemError
from verigan.pipeline.problem import load_problem
from verigan.pipeline.run import run


def test_run_with_the_unrolled_method_names_it_and_keeps_the_paper_beside_it(tmp_path):
    problem = load_problem(
        write_problem(tmp_path / "p", '[reach]\nmethod = "unrolled"\nmax_level = 1\nsets_level = 3', grid=(8, 8),
                      max_splits=20)
    )  # fmt: skip
    assert problem.reach.method == "unrolled" and problem.reach.steps_per_edge == 2 and problem.reach.sets_level == 3
    summary = run(problem, tmp_path / "out")
    h, r = summary["headline"], summary["reach"]
    assert h["reach_method"] == "unrolled" and h["steps_per_edge"] == 2
    assert r["rounds"] >= 1 and h["p1_safe_cells"] >= r["paper_p1_safe_cells"]
    assert h["p2_converged_step"] is None or h["p2_converged_step"] % 2 == 0
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Reachability method: <b>unrolled</b>" in page and "<th>paper</th><th>unrolled</th>" in page
    assert r["sets_level"] == 3 and "also propagated on 8 × 8 sub-cells" in page
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["headline"]["reach_method"] == "unrolled"
    again = run(problem, tmp_path / "out")  # everything found in the store
    assert again["headline"] == summary["headline"] and again["reach"]["boxes_computed"] == 0


def test_the_default_method_is_the_papers(tmp_path):
    summary = run(load_problem(write_problem(tmp_path / "p")), tmp_path / "out")
    assert summary["headline"]["reach_method"] == "paper"
    assert "Reachability method: <b>paper</b>" in (tmp_path / "out" / "report.html").read_text()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ('[reach]\nmethod = "best"', "reach.method: 'best'"),
        ('[reach]\nmethod = "subcell"\nsteps_per_edge = 2', "reach.steps_per_edge: 2"),
        ("[reach]\nbudget = -1", "reach.budget: -1"),
        ("[reach]\nmax_level = 9", "reach.max_level: 9"),
        ("[reach]\ngraph_level = 4", "reach.graph_level: 4"),
        ("[reach]\nsets_level = 5", "reach.sets_level: 5: must be between 0 and 4"),
        ("[reach]\npieces = [2, 0]", "reach.pieces: 2 × 0: each must be between 1 and 64"),
        ("[reach]\npieces = [2]", "reach.pieces: must be a list of 2 integers"),
        ("[reach]\nsteps = 2", "unknown key reach.steps"),
    ],
)
def test_reach_table_refusals_name_the_key(tmp_path, extra, message):
    with pytest.raises(ProblemError, match=message.replace(".", r"\.").replace("(", r"\(")):
        load_problem(write_problem(tmp_path / "p", extra))
