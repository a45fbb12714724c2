"""Exceptions shared by every module: one place, one hierarchy."""

from __future__ import annotations


class NeedleOmplError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(NeedleOmplError, ValueError):
    """A file, field or argument is malformed or inconsistent.

    The message always names where the problem is (``source``: a file or argument) and which
    ``field`` holds it, so the command line can print it as one line.
    """

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}")


class UnsolvableError(NeedleOmplError):
    """A scene admits no plan at all (for example the target lies inside an obstacle)."""
