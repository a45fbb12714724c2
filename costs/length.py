"""Path-length objective: sum-combine, identity 0.

The motion cost of a piece is the difference of the depths (arc length back from the target)
stored at its ends, so a path's cost is its insertion length (mm), equal to
:attr:`needle_ompl.path.NeedlePath.total_length`.
"""

from __future__ import annotations

from ompl import base as ob

from needle_ompl.space import DEPTH


class LengthObjective(ob.OptimizationObjective):
    """C(path) = sum of arc lengths (mm)."""

    def __init__(self, si) -> None:
        super().__init__(si)

    def stateCost(self, s) -> ob.Cost:
        return ob.Cost(0.0)

    def motionCost(self, s1, s2) -> ob.Cost:
        return ob.Cost(abs(s2[1][DEPTH] - s1[1][DEPTH]))

    def combineCosts(self, c1: ob.Cost, c2: ob.Cost) -> ob.Cost:
        return ob.Cost(c1.value() + c2.value())

    def identityCost(self) -> ob.Cost:
        return ob.Cost(0.0)
