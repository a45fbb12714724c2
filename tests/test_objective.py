"""The cost contract (needle_ompl/objective.py): cost_after folded over a plan's edges is the
objective's path_cost, and RG-RRT's tree holds the cost_after of every edge it grows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ompl import base as ob
from ompl import util as ou

from needle_ompl import force
from needle_ompl.objective import Edge, SearchObjective
from needle_ompl.path import NeedlePath
from needle_ompl.planners.bottleneck import BottleneckPlanner
from needle_ompl.planners.rgrrt import RGRRT
from needle_ompl.problem import NeedleProblem, path_cost_value
from needle_ompl.scenes.random_spheres import random_spheres_scene


def random_paths(rng: np.random.Generator, kappa_max: float, n: int = 8) -> list[NeedlePath]:
    out = []
    for _ in range(n):
        k = int(rng.integers(1, 7))
        kappa = rng.uniform(0.0, kappa_max, k) * (rng.random(k) < 0.8)
        out.append(NeedlePath(kappa, rng.uniform(-math.pi, math.pi, k), rng.uniform(2.0, 30.0, k),
                              np.zeros(3), np.eye(3)))
    return out


@pytest.mark.parametrize("objective", ["force", "length"])
def test_cost_after_folded_over_a_plan_is_its_path_cost(objective):
    scene = random_spheres_scene(1)
    problem = NeedleProblem(scene, objective)
    for path in random_paths(np.random.default_rng(4), scene.needle.kappa_max):
        stored = path_cost_value(problem.control_path_of(path))  # tracks_after, edge by edge
        expected = (force.bottleneck_cost(path.curvature, path.length, scene.force_model)
                    if objective == "force" else float(np.sum(path.length)))
        assert stored == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert problem.objective.path_cost(problem, path) == pytest.approx(expected, rel=1e-12, abs=1e-12)


class EdgesAndTurns(SearchObjective):
    """C = number of edges + sum of |wrap(phi - phi of the distal edge)| (a test cost)."""

    combine = "sum"

    def cost_after(self, edge: Edge) -> float:
        d = 0.0 if edge.distal is None else edge.phi - edge.distal[1]
        return edge.cost + 1.0 + abs(math.atan2(math.sin(d), math.cos(d)))


def test_rgrrt_grows_its_tree_by_the_objectives_cost_after():
    scene = random_spheres_scene(2)
    problem = NeedleProblem(scene, "length")
    problem.objective = EdgesAndTurns(problem.si)  # any SearchObjective: the search asks it
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    inner = RGRRT(problem.si, problem, seed=5)
    driver = BottleneckPlanner(problem.si, problem, inner, refine_plans=False)
    problem.ss.setPlanner(driver)
    problem.ss.setup()
    driver.solve(ob.PlannerTerminationCondition(lambda: inner.stats["iterations"] >= 3000))
    t = inner.tree
    assert t.n > 100
    for j in range(t.n):  # the key of every node, recomputed along its branch from the root
        ids = t.branch(j)
        phis = [t.ctrl[i, 1] for i in ids[1:]]
        d = np.diff(phis)
        expected = len(phis) + float(np.abs(np.arctan2(np.sin(d), np.cos(d))).sum())
        assert t.key[j] == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert driver.trace, "no plan in 3000 iterations"
    costs = [e.objective_cost for e in driver.trace]
    assert all(b < a for a, b in zip(costs, costs[1:], strict=False))  # c_max fell by this cost
    best = driver.best_path
    d = np.diff(best.bend_angle)
    assert costs[-1] == pytest.approx(best.n_segments + float(np.abs(np.arctan2(np.sin(d), np.cos(d))).sum()))


def test_an_objective_must_say_how_its_costs_combine():
    bad = type("Bad", (SearchObjective,), {"combine": "min"})
    with pytest.raises(ValueError, match="combine must be one of"):
        bad(NeedleProblem(random_spheres_scene(0)).si)
