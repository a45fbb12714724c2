"""Alternative plans through different parts of the skin (``plan --alternatives K``).

Greedy exclusion: plan on the scene's admissible skin (:mod:`needle_ompl.regions.skin`); exclude the
ball of radius ``spacing`` around that plan's entry point from the skin; plan again; and so
on, K runs of the same budget and seed (or until a run finds nothing). Every entry point then
lies at least ``spacing`` from every other (each later one lies outside the earlier balls).
The plans are returned ranked by cost (bottleneck force, or length for the length objective),
best first.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from ..errors import InputError
from ..scene import Scene
from .planning import PlanResult

DEFAULT_SPACING = 20.0
"""mm between the entry points of alternative plans."""


def alternatives(scene: Scene, count: int, spacing: float, plan_once: Callable[[Scene], PlanResult]
                 ) -> list[PlanResult]:
    """Up to ``count`` solved results of ``plan_once``, entry points >= ``spacing`` apart, ranked."""
    if scene.skin is None:
        raise InputError("--alternatives", "", "needs a scene that enters through the skin "
                         "(insertion.region: skin; scene from-segmentation --entry skin)")
    found: list[PlanResult] = []
    current = scene
    for i in range(count):
        result = plan_once(current)
        if not result.solved:
            break
        found.append(dataclasses.replace(result, scene=scene))
        if i + 1 < count:
            try:
                current = dataclasses.replace(current, skin=current.skin.without(result.path.start_position,
                                                                                  spacing))
            except InputError:  # the skin is used up
                break
    return sorted(found, key=lambda r: _cost(r))


def _cost(result: PlanResult) -> float:
    from .. import force

    p = result.path
    if result.objective == "length":
        return p.total_length
    return force.bottleneck_cost(p.curvature, p.length, result.scene.force_model, p.tissue)


def numbered(out: Path, rank: int) -> Path:
    """The file of the plan of rank ``rank`` (1: ``out`` itself; 2: ``out.2.json``, ...)."""
    if rank == 1:
        return out
    name = out.name
    stem = name[: -len(".json")] if name.endswith(".json") else name
    return out.with_name(f"{stem}.{rank}.json")
