"""Registry of planner, cost and scene plugins, read from entry points.

Groups: ``needle_ompl.planners`` (factory ``(si, problem) -> ob.Planner``),
``needle_ompl.costs`` (``ob.OptimizationObjective`` subclass taking ``si``) and
``needle_ompl.scenes`` (scene generators). A third-party distribution adds a plugin by declaring
an entry point in one of these groups. The installed distributions' entry points are read once
per process (one pass over every distribution's metadata, some 20 ms with the test and docs
tools installed), not once per lookup.
"""

from __future__ import annotations

import functools
from importlib.metadata import EntryPoints, entry_points
from typing import Any

from .errors import InputError


@functools.cache
def _installed() -> EntryPoints:
    return entry_points()


def _group(name: str) -> dict[str, Any]:
    return {ep.name: ep for ep in _installed().select(group=name)}


def names(kind: str) -> list[str]:
    """Registered plugin names of ``kind`` ("planners", "costs" or "scenes")."""
    return sorted(_group(f"needle_ompl.{kind}"))


def load(kind: str, name: str) -> Any:
    """The object a plugin entry point names; unknown names raise InputError."""
    eps = _group(f"needle_ompl.{kind}")
    if name not in eps:
        known = ", ".join(sorted(eps))
        raise InputError(f"--{kind[:-1]}", "", f"unknown {kind[:-1]} {name!r} (known: {known})")
    return eps[name].load()


def cost_class(name: str) -> Any:
    return load("costs", name)


def planner_factory(name: str) -> Any:
    return load("planners", name)
