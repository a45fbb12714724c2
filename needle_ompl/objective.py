"""The contract of a cost plugin: cost-to-come, its update per search edge, and its twin on a plan.

Every node of the backward search (RG-RRT's tree, the COST slot of an OMPL state) carries its
cost-to-come c: the cost of the partial plan from the target back to that node (identity 0 at
the target). Extending a node by one more proximal segment, an :class:`Edge`, the search asks
the objective for the cost-to-come after it, :meth:`SearchObjective.cost_after`; it prunes
every node whose cost-to-come exceeds the threshold c_max, and the bottleneck driver lowers
c_max to C(plan) / (1 + eps) after each plan (:mod:`needle_ompl.planners.bottleneck`). So a
cost must be monotone along a branch, ``cost_after(e) >= e.cost``, and the cost of a plan is
the cost-to-come at its base.

``combine`` says how a plan's cost is made from its edges, for OMPL's view of the objective
(``identityCost`` is 0):

- ``"max"``: C = the largest of per-edge values (``stateCost`` the stored cost-to-come,
  ``motionCost`` the larger end cost, ``combineCosts`` max), e.g. the bottleneck shaft force;
- ``"sum"``: C = the sum of per-edge increments (``stateCost`` 0, ``motionCost`` the
  difference of the end costs, ``combineCosts`` +), e.g. the insertion length.

:meth:`SearchObjective.path_cost` is the same C on a forward plan (a NeedlePath, base ->
tip) in numpy: for every plan, folding ``cost_after`` over its segments from the tip back to
the base gives ``path_cost`` (``tests/test_objective.py`` checks it for each registered cost).

A cost plugin is a subclass registered in the entry-point group ``needle_ompl.costs``; its
constructor takes OMPL's SpaceInformation only. The force and length objectives are
refined after the search (:mod:`needle_ompl.planners.refine`); a plugin's plans are the
search's own (planned with RG-RRT, whose tree holds the edges ``cost_after`` is asked about).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from ompl import base as ob

from .space import COST

COMBINE = ("max", "sum")


class Edge(NamedTuple):
    """One backward edge of the search: a segment added proximal to a node (units mm, 1/mm,
    rad, mN/mm)."""

    cost: float
    """Cost-to-come at the node (the partial plan distal to the edge)."""
    edge_force: float
    """The largest shaft-force term f_perp the new segment adds, given the force tracks at the
    node (the partial plan's bottleneck after the edge is max(its bottleneck before, this))."""
    kappa: float
    phi: float
    """Bend angle of the segment (rad, in the frame transported along the needle without
    twist: consecutive segments with equal phi bend in one plane)."""
    length: float
    depth: float
    """Arc length from the target back to the node (mm)."""
    distal: tuple[float, float] | None
    """(kappa, phi) of the segment distal to this one; None when the node is the target."""
    position: np.ndarray
    rotation: np.ndarray
    """Tip frame at the node, where the edge starts (it runs backward, toward the base)."""


class SearchObjective(ob.OptimizationObjective):
    """An OMPL objective over stored cost-to-come, with the search's update and a numpy twin."""

    combine = "max"
    """``"max"`` or ``"sum"`` (module docstring)."""
    unit = ""
    """Unit of the cost, for messages (e.g. ``mN/mm``, ``mm``)."""
    inline: str | None = None
    """``"force"`` or ``"length"`` for the built-in costs, whose ``cost_after`` is the search's
    own bottleneck or depth: RG-RRT and the problem then compute it without the call (an Edge
    and a call per edge halve the search's speed). None for every other cost; a subclass that
    changes ``cost_after`` sets it back to None."""

    def __init__(self, si) -> None:
        super().__init__(si)
        if self.combine not in COMBINE:
            raise ValueError(f"{type(self).__name__}.combine must be one of {COMBINE}, got {self.combine!r}")

    def cost_after(self, edge: Edge) -> float:
        """Cost-to-come after ``edge``; at least ``edge.cost``."""
        raise NotImplementedError

    def path_cost(self, problem: Any, path: Any) -> float:
        """C of a forward plan (a :class:`~needle_ompl.path.NeedlePath`) of ``problem`` (a
        :class:`~needle_ompl.problem.NeedleProblem`), equal to ``cost_after`` folded over its
        edges."""
        raise NotImplementedError

    # -- OMPL's view ----------------------------------------------------------------------------

    def stateCost(self, s) -> ob.Cost:
        return ob.Cost(s[1][COST] if self.combine == "max" else 0.0)

    def motionCost(self, s1, s2) -> ob.Cost:
        if self.combine == "max":
            return ob.Cost(max(s1[1][COST], s2[1][COST]))
        return ob.Cost(abs(s2[1][COST] - s1[1][COST]))

    def combineCosts(self, c1: ob.Cost, c2: ob.Cost) -> ob.Cost:
        if self.combine == "max":
            return ob.Cost(max(c1.value(), c2.value()))
        return ob.Cost(c1.value() + c2.value())

    def identityCost(self) -> ob.Cost:
        return ob.Cost(0.0)
