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
