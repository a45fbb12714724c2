"""Bottleneck shaft-force objective: max-combine, identity 0.

Every state carries its cost-to-come (the bottleneck f_perp of the partial path from the target
back to that state, mN/mm), so stateCost reads it, motionCost is the larger of the two ends and
costs combine with max. On a finished path this equals :func:`needle_ompl.force.bottleneck_cost`
of the path (the backward two-track recursion is exact).
"""

from __future__ import annotations

from ompl import base as ob

from needle_ompl.space import COST


class MaxForceObjective(ob.OptimizationObjective):
    """C(path) = max over states of the stored bottleneck force (mN/mm)."""

    def __init__(self, si) -> None:
        super().__init__(si)

    def stateCost(self, s) -> ob.Cost:
        return ob.Cost(s[1][COST])

    def motionCost(self, s1, s2) -> ob.Cost:
        return ob.Cost(max(s1[1][COST], s2[1][COST]))

    def combineCosts(self, c1: ob.Cost, c2: ob.Cost) -> ob.Cost:
        return ob.Cost(max(c1.value(), c2.value()))

    def identityCost(self) -> ob.Cost:
        return ob.Cost(0.0)
