"""The ``turns`` cost: insertion length plus a charge for every turn of the bevel.

For a plan of segments i = 0 .. n-1 (base -> tip) with lengths l_i and bend angles phi_i,

    C = sum_i l_i + W * sum_{i=1}^{n-1} |wrap(phi_i - phi_{i-1})|      (mm)

where wrap(a) = atan2(sin a, cos a) lies in (-pi, pi] and W = :data:`WEIGHT` mm/rad. A bend
angle is measured in the frame carried along the needle without twist, so two consecutive
segments with equal phi bend in one plane and |wrap(phi_i - phi_{i-1})| is the turn of the
needle's base (and bevel) between them; every segment counts, straight ones too (its phi is
where the bevel faces). One turn of pi/2 costs as much as W * pi/2 mm of needle.

The cost sums per-edge increments (``combine = "sum"``): a backward edge of length l with bend
angle phi, added proximal to a segment with bend angle phi_d, adds l + W |wrap(phi - phi_d)|
(just l when it is the first, at the target). That is never negative, so the cost-to-come
only grows along a branch, as the search's pruning needs.
"""

from __future__ import annotations

import math

import numpy as np

from needle_ompl.objective import Edge, SearchObjective

WEIGHT = 5.0
"""W: mm of insertion length one radian of bevel turn costs."""


def turn(a: float) -> float:
    """|wrap(a)|: the smaller angle (rad) of a turn by a."""
    return abs(math.atan2(math.sin(a), math.cos(a)))


class TurnsObjective(SearchObjective):
    """C = insertion length + W * total bevel turn (module docstring), mm."""

    combine = "sum"
    unit = "mm"

    def cost_after(self, edge: Edge) -> float:
        turned = 0.0 if edge.distal is None else turn(edge.phi - edge.distal[1])
        return edge.cost + edge.length + WEIGHT * turned

    def path_cost(self, problem, path) -> float:
        d = np.diff(path.bend_angle)
        turns = np.abs(np.arctan2(np.sin(d), np.cos(d)))
        return float(path.total_length + WEIGHT * turns.sum())
