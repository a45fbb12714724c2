"""Small validators that turn untrusted values into checked floats and arrays, and output
folders that are checked up front and created (with their parents) when written into.

Every failure raises :class:`~needle_ompl.errors.InputError` naming the source and field.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError


def number(
    source: str,
    field: str,
    value: Any,
    *,
    minimum: float | None = None,
    strict: bool = False,
    maximum: float | None = None,
) -> float:
    """A finite float, optionally bounded below (``strict``: exclusive) and above."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(source, field, f"expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(source, field, f"must be finite, got {x}")
    if minimum is not None:
        if strict and x <= minimum:
            raise InputError(source, field, f"must be > {minimum:g}, got {x:g}")
        if not strict and x < minimum:
            raise InputError(source, field, f"must be >= {minimum:g}, got {x:g}")
    if maximum is not None and x > maximum:
        raise InputError(source, field, f"must be <= {maximum:g}, got {x:g}")
    return x


def vector(source: str, field: str, value: Any, size: int = 3, *, nonzero: bool = False) -> np.ndarray:
    """A finite float vector of the given size (``nonzero``: its norm must be positive)."""
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != size:
        raise InputError(source, field, f"expected a list of {size} numbers, got {value!r}")
    out = np.array([number(source, f"{field}[{i}]", v) for i, v in enumerate(value)], dtype=float)
    if nonzero and not np.linalg.norm(out) > 0.0:
        raise InputError(source, field, "must have non-zero length")
    return out


def mapping(source: str, field: str, value: Any) -> Mapping[str, Any]:
    """A JSON/YAML object."""
    if not isinstance(value, Mapping):
        raise InputError(source, field, f"expected an object, got {type(value).__name__}")
    return value


def require(source: str, obj: Mapping[str, Any], key: str, prefix: str = "") -> Any:
    """``obj[key]``, or an error naming the missing field."""
    if key not in obj:
        raise InputError(source, prefix + key, "missing")
    return obj[key]


def no_unknown_keys(source: str, obj: Mapping[str, Any], allowed: set[str], prefix: str = "") -> None:
    """Reject keys outside ``allowed`` (typos must not be silently ignored)."""
    for key in obj:
        if key not in allowed:
            raise InputError(source, prefix + str(key), "unknown key")


def read_text(path: Path) -> str:
    """A file's text; a missing or unreadable file raises InputError naming it."""
    try:
        return path.read_text()
    except FileNotFoundError:
        raise InputError(str(path), "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), "", f"cannot read: {exc}") from None


def output_folder(folder: str | Path, field: str) -> Path:
    """``folder`` checked as a place to write into: a folder, or a path whose nearest existing
    ancestor is a folder (so it can be created); creates nothing. Else InputError naming ``field``."""
    folder = Path(folder)
    probe = folder
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(field, "", f"{probe} is not a folder, so {folder} cannot be written into")
    return folder


@contextmanager
def created_folder(folder: str | Path, field: str) -> Iterator[Path]:
    """``folder`` (:func:`output_folder`) created with any missing parents for the writes in the
    ``with`` block; if the block raises, the folders it created are removed again while empty."""
    folder = output_folder(folder, field)
    new = [p for p in (folder, *folder.parents) if not p.exists()]  # deepest first
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(field, "", f"cannot create the folder {folder}: {exc.strerror or exc}") from None
    try:
        yield folder
    except BaseException:
        for p in new:
            try:
                p.rmdir()
            except OSError:
                break
        raise
