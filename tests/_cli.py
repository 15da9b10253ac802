"""Shared CLI test helper: a refused command prints one error line, no traceback."""

from verigan.cli.main import main


def one_line_error(capsys, argv, *fragments):
    """``verigan argv`` exits with 2 and one ``verigan: error:`` line holding every fragment."""
    assert main(argv) == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("verigan: error: "), err
    assert len(err.strip().splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, err
