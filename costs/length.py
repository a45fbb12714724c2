"""Path-length objective: sum-combine, identity 0.

The cost-to-come is the depth (arc length back from the target, mm): an edge adds its length,
and the motion cost of a piece is the difference of the costs at its ends, so a path's cost is
its insertion length, equal to :attr:`needle_ompl.path.NeedlePath.total_length`.
"""

from __future__ import annotations

from needle_ompl.objective import Edge, SearchObjective


class LengthObjective(SearchObjective):
    """C(path) = sum of arc lengths (mm)."""

    combine = "sum"
    unit = "mm"
    inline = "length"

    def cost_after(self, edge: Edge) -> float:
        return edge.cost + edge.length

    def path_cost(self, problem, path) -> float:
        return float(path.total_length)
