"""Alternative plans of a skin-entry scene in the viewer: ranked by cost, labelled by rank.

``plan --alternatives K`` writes the K best plans through different parts of the skin, each
with its ``entry`` (``point``, ``normal``, ``angle``). Shown together (in any order), the plans
with an entry point are ranked per objective by that objective's cost, as
:func:`needle_ompl.driver.alternatives.alternatives` ranks them: the length (mm) for the length
objective, else the bottleneck f_perp (mN/mm). When an objective has two or more of them they
are labelled ``alternative 1``, ``alternative 2``, ... (``<objective> alternative k`` when
several objectives are shown) and captioned with their cost for the legend
(``alternative 2: 4.69 mN/mm``). Plans without an entry point come first, in their order; then
the alternatives by objective (first shown first) and rank; every plan takes the identity
colour of its new place (:data:`needle_ompl.viz.colours.PLAN_COLOURS`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from .colours import PLAN_COLOURS, PlanView


def entry_point(view: PlanView) -> tuple[np.ndarray, np.ndarray | None] | None:
    """The plan's recorded entry (point, inward normal or None), mm; None without a point."""
    entry = view.plan.get("entry")
    if not isinstance(entry, dict) or entry.get("point") is None:
        return None
    normal = entry.get("normal")
    return np.asarray(entry["point"], float), None if normal is None else np.asarray(normal, float)


def objective_cost(view: PlanView) -> tuple[float, str]:
    """(cost, its text) of the plan's objective: length for ``length``, else the bottleneck."""
    if view.plan.get("objective") == "length":
        return view.length, f"{view.length:.1f} mm"
    return view.peak.cost, f"{view.peak.cost:#.3g} mN/mm"


def rank_alternatives(views: Sequence[PlanView]) -> list[PlanView]:
    """``views`` reordered, relabelled and recoloured as the module docstring says."""
    fixed = [v for v in views if entry_point(v) is None]
    groups: dict[str, list[PlanView]] = {}
    for v in views:
        if entry_point(v) is not None:
            groups.setdefault(str(v.plan.get("objective") or "plan"), []).append(v)
    ranked: list[PlanView] = []
    for objective, members in groups.items():
        members = sorted(members, key=lambda v: objective_cost(v)[0])
        if len(members) < 2:
            ranked += members
            continue
        prefix = "alternative" if len(groups) == 1 else f"{objective} alternative"
        for rank, v in enumerate(members, 1):
            label = f"{prefix} {rank}"
            ranked.append(dataclasses.replace(v, label=label, caption=f"{label}: {objective_cost(v)[1]}"))
    out = fixed + ranked
    return [dataclasses.replace(v, colour=PLAN_COLOURS[i % len(PLAN_COLOURS)]) for i, v in enumerate(out)]
