"""Bottleneck shaft-force objective: max-combine, identity 0.

Every state carries its cost-to-come (the bottleneck f_perp of the partial path from the target
back to that state, mN/mm): an edge makes it max(c, the largest f_perp term the edge adds),
and states combine with max. On a finished path this equals :func:`needle_ompl.force.bottleneck_cost`
of the path (the backward two-track recursion is exact).
"""

from __future__ import annotations

from needle_ompl import force
from needle_ompl.objective import Edge, SearchObjective


class MaxForceObjective(SearchObjective):
    """C(path) = max over states of the stored bottleneck force (mN/mm)."""

    combine = "max"
    unit = "mN/mm"
    inline = "force"

    def cost_after(self, edge: Edge) -> float:
        return max(edge.cost, edge.edge_force)

    def path_cost(self, problem, path) -> float:
        return force.bottleneck_cost(path.curvature, path.length, problem.params, path.tissue)
