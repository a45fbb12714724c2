"""Names made unique for display and files."""

from __future__ import annotations

from collections.abc import Iterable


def unique_names(names: Iterable[str]) -> list[str]:
    """``names`` in order, each repeat of an earlier one suffixed `` (2)``, `` (3)``, ... (the
    first number at which it is new)."""
    out: list[str] = []
    for base in names:
        name, k = base, 1
        while name in out:
            k += 1
            name = f"{base} ({k})"
        out.append(name)
    return out
