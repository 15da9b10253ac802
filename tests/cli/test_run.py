"""``verigan run``: flags override the problem, it says where the report is, errors are one line, exit 2."""

from __future__ import annotations

import json

from tests.pipeline._fixtures import write_problem
from verigan.cli.main import main


def test_run_prints_where_the_report_is_and_flags_override(tmp_path, capsys):
    path = write_problem(tmp_path / "p")
    out = tmp_path / "out"
    code = main(
        [
            "run",
            str(path),
            "--out",
            str(out),
            "--grid",
            "2",
            "3",
            "--tol",
            "0.5",
            "--max-splits",
            "3",
            "--latent-bound",
            "0.5",
            "--chunk-size",
            "2",
            "--recall-images",
            "0",
            "--no-simulate",
            "--workers",
            "1",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert f"wrote {out / 'report.html'}" in text and f"wrote {out / 'summary.json'}" in text
    assert "P1 " in text and "P2 " in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["grid"] == [2, 3] and summary["settings"]["latent_bound"] == 0.5
    s = summary["settings"]["settings"]
    assert (s["tol"], s["max_splits"], s["chunk_size"]) == (0.5, 3, 2)
    assert summary["bounds"]["cells"] == 6 and summary["bounds"]["chunks"] == 3
    assert (
        main(
            [
                "run",
                str(path),
                "--out",
                str(out),
                "--grid",
                "2",
                "3",
                "--tol",
                "0.5",
                "--max-splits",
                "3",
                "--latent-bound",
                "0.5",
                "--chunk-size",
                "2",
                "--no-simulate",
                "--recall-images",
                "0",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    assert "reused 3 of 3 bound chunks" in capsys.readouterr().out


def test_run_errors_are_one_line(tmp_path, capsys):
    path = write_problem(tmp_path / "p", "colour = 1")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "unknown key colour" in err and str(path) in err and "Traceback" not in err
    good = write_problem(tmp_path / "q")
    for flags, message in (
        (["--grid", "0", "2"], "--grid 0 2: must be positive"),
        (["--tol", "-1"], "settings.tol = -1.0 is out of range"),
        (["--latent-bound", "0"], "--latent-bound 0.0: must be positive"),
        (["--latent-bound", "inf"], "--latent-bound inf: must be positive and finite"),
        (["--tol", "inf"], "settings.tol = inf is out of range"),
        (["--seed", "-1"], "settings.seed = -1 is out of range"),
        (["--out", str(good)], "is a file; the output is a folder"),
    ):
        assert main(["run", str(good), "--out", str(tmp_path / "o"), *flags]) == 2
        assert message in capsys.readouterr().err
    assert main(["run", str(tmp_path / "absent.toml")]) == 2
    assert "no such configuration file" in capsys.readouterr().err


def test_run_method_flags_override_the_problem_and_refuse_one_line(tmp_path, capsys):
    from tests._cli import one_line_error

    path = write_problem(tmp_path / "p")
    out = tmp_path / "out"
    base = ["run", str(path), "--out", str(out), "--grid", "3", "3", "--recall-images", "0", "--no-simulate"]
    assert main([*base, "--method", "subcell", "--budget", "60"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["headline"]["reach_method"] == "subcell" and summary["settings"]["reach"]["budget"] == 60.0
    capsys.readouterr()
    one_line_error(capsys, [*base, "--method", "subcell", "--steps-per-edge", "2"], "--steps-per-edge 2")
