"""One exception tree for verigan; the CLI maps each class to one line and an exit code."""

from __future__ import annotations


class VeriganError(Exception):
    """Base of every error verigan raises on purpose.

    The message names the file (or argument) and the problem; ``hint`` says what to do about it.
    """

    exit_code = 2

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message)
        self.hint = hint


class InputError(VeriganError):
    """A file or argument the user gave is malformed, missing or inconsistent."""


class ProblemError(VeriganError):
    """A verification problem that cannot be posed soundly (e.g. a box outside a network's domain)."""


class StoreError(VeriganError):
    """A result file or store is corrupt or belongs to different settings."""


class DependencyError(VeriganError):
    """An optional dependency (a pip extra) that the feature asked for is not installed."""


def read_text(path, what: str = "text") -> str:
    """The text of a file the user gave; one `InputError` naming it when it is missing, unreadable or not
    ``what`` (UTF-8 text, e.g. "NNet text"). The one reader of such files (networks, properties, tables)."""
    from pathlib import Path

    path = Path(path)
    try:
        return path.read_text()
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: cannot read as {what} ({e})") from None
    except OSError as e:
        raise _unreadable(path, e) from None


def read_bytes(path) -> bytes:
    """The bytes of a file the user gave; one `InputError` naming it when it is missing or unreadable."""
    from pathlib import Path

    path = Path(path)
    try:
        return path.read_bytes()
    except OSError as e:
        raise _unreadable(path, e) from None


def _unreadable(path, e: OSError) -> InputError:
    if isinstance(e, FileNotFoundError):
        return InputError(f"{path}: no such file")
    return InputError(f"{path}: cannot read ({e.strerror or type(e).__name__})")
