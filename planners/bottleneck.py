"""The paper's Algorithm 1 (bottleneck-cost planner) as an OMPL planner around an inner one.

    c_max <- inf
    while time allows:
        pi <- ALG(q0, G, O, C, c_max)        # the inner planner prunes edges above c_max
        c_max <- C(pi) / (1 + eps)
        report pi

At a cost of 0 (a straight needle: no shaft force) c_max stays 0 and the search goes on for
shorter plans of the same cost: a tie replaces the best plan only when it is shorter.
Every improved solution is added to this planner's problem definition and to ``trace``
(time since the inner planner was set up at which it returned the solution, bottleneck force,
length, and the c_max in force when it was found). The inner planner works on its own
ProblemDefinition; OMPL's planners are cleared before each call (a fresh tree, as the paper
calls ALG anew), RG-RRT keeps its tree (nodes above the new threshold stop being candidates)
and restarts on its own iteration limit.
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass

from ompl import base as ob

from needle_ompl import force
from needle_ompl.path import NeedlePath
from needle_ompl.problem import NeedleProblem, path_cost_value
from needle_ompl.space import read_state

DEFAULT_EPSILON = 1e-4


@dataclass(frozen=True)
class TraceEntry:
    """One improved solution: seconds since start, bottleneck force (mN/mm), length (mm)."""

    time: float
    max_force: float
    length: float
    c_max: float
    objective_cost: float


class BottleneckPlanner(ob.Planner):
    """Algorithm 1 around ``inner`` (RG-RRT or an OMPL control planner)."""

    def __init__(self, si, problem: NeedleProblem, inner: ob.Planner, epsilon: float = DEFAULT_EPSILON,
                 on_solution: Callable[[TraceEntry], None] | None = None, name: str | None = None) -> None:
        super().__init__(si, name or f"Bottleneck[{inner.getName()}]")
        if not epsilon > 0:
            raise ValueError("epsilon must be positive")
        self.problem = weakref.proxy(problem)
        self.inner = inner
        self.epsilon = float(epsilon)
        self.on_solution = on_solution
        self.trace: list[TraceEntry] = []
        self.best_path: NeedlePath | None = None
        self.solutions: list[NeedlePath] = []
        """Every solution of the search, in the order found (each cheaper than the last, or as
        cheap and shorter)."""
        self.first_solution_time: float | None = None
        self._keeps_tree = hasattr(inner, "tree")
        self._pdef: ob.ProblemDefinition | None = None

    def setup(self) -> None:
        """Set up the inner planner on its own ProblemDefinition and load every compiled
        check the search uses (:meth:`NeedleProblem.warm`), outside any time budget."""
        super().setup()
        self._prepare_inner()
        self.problem.warm()

    def clear(self) -> None:
        super().clear()
        self.inner.clear()
        self._pdef = None
        self.trace = []
        self.best_path = None
        self.solutions = []
        self.first_solution_time = None

    def _prepare_inner(self) -> ob.ProblemDefinition:
        if self._pdef is None:
            self._pdef = self._inner_pdef()
            self.inner.setProblemDefinition(self._pdef)
            self.inner.setup()
        return self._pdef

    def _inner_pdef(self) -> ob.ProblemDefinition:
        pdef = ob.ProblemDefinition(self.getSpaceInformation())
        outer = self.getProblemDefinition()
        inputs = self.getPlannerInputStates()
        while (st := inputs.nextStart()) is not None:
            pdef.addStartState(st)
        if pdef.getStartStateCount() == 0:
            raise RuntimeError("the problem has no start state")
        pdef.setGoal(outer.getGoal())
        return pdef

    def solve(self, ptc) -> ob.PlannerStatus:
        prob = self.problem
        prob.threshold.value = math.inf
        pdef = self._prepare_inner()
        pdef.clearSolutionPaths()
        t0 = time.perf_counter()  # like ompl.tools.Benchmark, time the search, not the setup
        solved = False
        while not ptc.eval():
            self.inner.solve(ptc)
            if not pdef.hasExactSolution():
                break
            found = time.perf_counter() - t0  # when the inner planner had it, before bookkeeping
            path = prob.finish(type(pdef.getSolutionPath())(pdef.getSolutionPath()))
            cost = path_cost_value(path)
            pdef.clearSolutionPaths()
            if not self._keeps_tree:
                self.inner.clear()
            if not cost <= prob.threshold.value or not _reaches_insertion(prob, path):
                continue
            needle_path = prob.path_from_control(path)
            if self.trace and not (cost < self.trace[-1].objective_cost
                                   or needle_path.total_length < self.best_path.total_length):
                continue  # a tie (the threshold stays at a cost of 0) only counts when shorter
            entry = TraceEntry(found,
                               force.bottleneck_cost(needle_path.curvature, needle_path.length, prob.params,
                                                     needle_path.tissue),
                               needle_path.total_length, prob.threshold.value, cost)
            self.trace.append(entry)
            self.best_path = needle_path
            self.solutions.append(needle_path)
            if self.first_solution_time is None:
                self.first_solution_time = entry.time
            self.getProblemDefinition().addSolutionPath(path, False, 0.0, self.getName())
            solved = True
            if self.on_solution is not None:
                self.on_solution(entry)
            prob.threshold.value = cost / (1.0 + self.epsilon)
        if solved:
            return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)
        return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)


def _reaches_insertion(prob: NeedleProblem, path) -> bool:
    """The path's last state lies in the insertion region (within its tolerance)."""
    p, _, _ = read_state(path.getState(path.getStateCount() - 1))
    return prob.region.contains(p)
