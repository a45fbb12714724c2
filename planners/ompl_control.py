"""OMPL's own control planners on the needle problem, as inner planners of Algorithm 1.

They drive the backward propagator of :mod:`needle_ompl.space`; the cost threshold reaches
them through the validity checker (a state whose cost-to-come exceeds c_max is invalid), and
the goal region accepts any state with a free single-arc connection to the insertion site.
EST and KPIECE1 use the default projection (tip position) registered by the problem.
"""

from __future__ import annotations

from ompl import control as oc

from needle_ompl.problem import NeedleProblem

GOAL_BIAS = 0.05


def make_rrt(si, problem: NeedleProblem, **_: object) -> oc.RRT:
    planner = oc.RRT(si)
    planner.setGoalBias(GOAL_BIAS)
    return planner


def make_est(si, problem: NeedleProblem, **_: object) -> oc.EST:
    return oc.EST(si)


def make_kpiece(si, problem: NeedleProblem, **_: object) -> oc.KPIECE1:
    return oc.KPIECE1(si)
