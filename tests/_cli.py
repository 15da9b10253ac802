"""Shared CLI test helpers: a refused command prints one error line, no traceback; `verigan bounds` arguments."""

from verigan.cli.main import main


def one_line_error(capsys, argv, *fragments):
    """``verigan argv`` exits with 2 and one ``verigan: error:`` line holding every fragment."""
    assert main(argv) == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("verigan: error: "), err
    assert len(err.strip().splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, err


def bounds_args(network, out, grid, *extra) -> list[str]:
    """``verigan bounds`` on ``network`` over a ``grid`` (n_p, n_θ) of p in [-2, 2], θ in [-3, 3], into ``out``."""
    return [
        "bounds",
        "--network",
        str(network),
        "--grid",
        *(str(n) for n in grid),
        "--p-range",
        "-2",
        "2",
        "--theta-range",
        "-3",
        "3",
        "--out",
        str(out),
        *extra,
    ]
