"""The paper's Algorithm 1 (bottleneck-cost planner) as an OMPL planner around an inner one.

    c_max <- inf
    while time allows:
        pi <- ALG(q0, G, O, C, c_max)        # the inner planner prunes edges above c_max
        c_max <- C(pi) / (1 + eps)
        report pi

With refinement on (``refine_plans``) each solution is first handed to
:func:`refine.refine` (the local optimiser, outside the search like OMPL's PathSimplifier):
the refined plan is the one reported and its cost sets c_max at once; the search then prunes
at :data:`RELAX` times it (a sampled plan costs more than its refined self). Once there is a
best plan, the search runs in slices, and between two slices one polishing round refines the
best plan with more segments (:meth:`BottleneckPlanner._polish`).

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

from .refine import STALL_TOL, ZERO_COST, Refinement, refine
from .refine import warm as warm_refinement
from .refine_segments import MAX_ROUNDS_MORE, round_start

DEFAULT_EPSILON = 1e-4
SLICE_ITERATIONS = 40 * 256
"""RG-RRT iterations per slice (some 0.1 s; a multiple of the 256 it runs between two checks
of its termination condition): polishing rounds and trees meet between slices."""
SLICE_SECONDS = 0.1
RELAX = {"force": 1.25, "length": 1.01}
"""With refinement: the search prunes at this multiple of the best refined cost (a sampled
force plan costs some 20-40 % more than its refined self, so pruning at the refined cost
would starve the search of the plans whose refinements beat it; sampled length plans are
within a fraction of a percent of theirs). A cost plugin's plans are not refined (factor 1)."""


@dataclass(frozen=True)
class TraceEntry:
    """One improved solution: seconds since start, bottleneck force (mN/mm), length (mm), the
    c_max it was found under (inf: none), its objective cost and, when refined, the cost it was
    refined from (``sampled_cost``, objective units), the seconds refinement took and where
    it came from."""

    time: float
    max_force: float
    length: float
    c_max: float
    objective_cost: float
    sampled_cost: float | None = None
    refine_time: float = 0.0
    source: str = "search"
    """``search`` (a solution of the search, refined if ``sampled_cost``), ``polish`` (a
    polishing round between slices) or ``polisher`` (a round of a pool's polisher)."""


class BottleneckPlanner(ob.Planner):
    """Algorithm 1 around ``inner`` (RG-RRT or an OMPL control planner)."""

    def __init__(self, si, problem: NeedleProblem, inner: ob.Planner, epsilon: float = DEFAULT_EPSILON,
                 on_solution: Callable[[TraceEntry], None] | None = None, name: str | None = None,
                 refine_plans: bool = True, relax: float | None = None) -> None:
        super().__init__(si, name or f"Bottleneck[{inner.getName()}]")
        if not epsilon > 0:
            raise ValueError("epsilon must be positive")
        self.problem = weakref.proxy(problem)
        self.inner = inner
        self.epsilon = float(epsilon)
        self.refine_plans = bool(refine_plans)
        self.relax = RELAX.get(problem.objective_name, 1.0) if relax is None else float(relax)
        self.on_solution = on_solution
        self.on_plan: Callable[[NeedlePath, float], None] | None = None
        """Called with every plan accepted and its cost (a pool's polisher's feed)."""
        self.trace: list[TraceEntry] = []
        self.best_path: NeedlePath | None = None
        self.solutions: list[NeedlePath] = []
        """Every solution of the search, in the order found (each cheaper than the last, or as
        cheap and shorter)."""
        self.first_solution_time: float | None = None
        self.first_solution: dict[str, float] | None = None
        """The search's first solution before refinement: its ``max_force`` and ``length``."""
        self.refinements: list[Refinement] = []
        """Every refinement run (of every solution the search returned), in order."""
        self.polishings = 0
        """How many of those were polishing rounds of the best plan."""
        self.on_slice: Callable[[list[TraceEntry], list[NeedlePath]], float] | None = None
        """Set by a pool of trees (:mod:`needle_ompl.driver.tree_pool`): called at the end of every
        slice with the improvements since the last call; returns the cheapest cost of any tree."""
        self.clock: float | None = None
        """perf_counter time the trace's times count from (default: the start of ``solve``)."""
        self.polish = True
        """Polish the best plan between slices (off in the search trees of a pool with a polisher)."""
        self.shared_updates = 0
        """How often another tree's cheaper plan lowered this tree's threshold."""
        self._shared = math.inf
        self._adopted: tuple[NeedlePath, float] | None = None
        self._reported = 0
        self._keeps_tree = hasattr(inner, "tree")
        self._pdef: ob.ProblemDefinition | None = None

    def setup(self) -> None:
        """Set up the inner planner on its own ProblemDefinition and load every compiled
        check the search uses (:meth:`NeedleProblem.warm`), outside any time budget."""
        super().setup()
        self._prepare_inner()
        self.problem.warm()
        if self.refine_plans:
            warm_refinement(self.problem)

    def clear(self) -> None:
        super().clear()
        self.inner.clear()
        self._pdef = None
        self.trace = []
        self.best_path = None
        self.solutions = []
        self.first_solution_time = None
        self.first_solution = None
        self.refinements = []
        self.polishings = 0
        self.shared_updates = 0
        self._shared = math.inf
        self._adopted = None
        self._reported = 0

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
        self._t0 = self.clock or time.perf_counter()  # like ompl.tools.Benchmark, time the search only
        self._polish_level = 0
        solved = False
        while not ptc.eval():
            sliced = self.on_slice is not None or self._polishing()
            self.inner.solve(self._slice(ptc) if sliced else ptc)
            if not pdef.hasExactSolution():
                if sliced and not ptc.eval():
                    if self.on_slice is not None:
                        self._share()
                    if self._polishing():
                        solved |= self._polish(ptc)
                    continue
                break
            found = time.perf_counter() - self._t0  # when the inner planner had it, before bookkeeping
            path = prob.finish(type(pdef.getSolutionPath())(pdef.getSolutionPath()))
            cost = path_cost_value(path)
            pdef.clearSolutionPaths()
            if not self._keeps_tree:
                self.inner.clear()
            if not cost <= prob.threshold.value or not _reaches_insertion(prob, path):
                continue
            needle_path = prob.path_from_control(path)
            if self.first_solution_time is None:  # the search's own first solution, as found
                self.first_solution_time = found
                self.first_solution = {"max_force": max_force(prob, needle_path),
                                       "length": needle_path.total_length}
            sampled, spent = None, 0.0
            if self.refine_plans and cost > ZERO_COST:
                r = refine(prob, needle_path, stop=ptc.eval)
                sampled, spent = cost, r.time
                self.refinements.append(r)
                if r.improved:
                    needle_path, cost = r.path, r.after
                    path = None
                found = time.perf_counter() - self._t0
            if self._accept(needle_path, path, cost, found, sampled, spent):
                solved = True
                self._polish_level = 0
        if solved:
            return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)
        return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)

    def _accept(self, needle_path: NeedlePath, path, cost: float, found: float, sampled: float | None,
                spent: float, source: str = "search") -> bool:
        """Report a plan if it is cheaper than the best (or as cheap and shorter) and lower
        c_max; ``path`` is its OMPL form (None: made from ``needle_path``)."""
        prob = self.problem
        if self.trace and not (cost < self.trace[-1].objective_cost
                               or (cost <= self.trace[-1].objective_cost
                                   and needle_path.total_length < self.best_path.total_length)):
            return False  # not cheaper; a tie (at a cost of 0) only counts when shorter
        entry = TraceEntry(found, max_force(prob, needle_path), needle_path.total_length,
                           prob.threshold.value, cost, sampled, spent, source)
        self.trace.append(entry)
        self.best_path = needle_path
        self.solutions.append(needle_path)
        path = prob.control_path_of(needle_path) if path is None else path
        self.getProblemDefinition().addSolutionPath(path, False, 0.0, self.getName())
        if self.on_solution is not None:
            self.on_solution(entry)
        if self.on_plan is not None:
            self.on_plan(needle_path, cost)
        prob.threshold.value = min(cost, self._shared) * self._factor()
        return True

    def _factor(self) -> float:
        """c_max per unit of the best cost: 1 / (1 + eps), times RELAX with refinement."""
        return (self.relax if self.refine_plans else 1.0) / (1.0 + self.epsilon)

    # -- trees sharing c_max -------------------------------------------------------------------

    @property
    def shared_cost(self) -> float:
        """The cheapest cost of any tree this tree was told at the last barrier (inf: none)."""
        return self._shared

    def unreported(self) -> tuple[list[TraceEntry], list[NeedlePath]]:
        """The improvements not yet handed to ``on_slice`` (and from now on counted as handed)."""
        start, self._reported = self._reported, len(self.trace)
        return self.trace[start:], self.solutions[start:]

    def _share(self) -> None:
        """End of a slice with other trees: hand over this tree's improvements, take the
        cheapest cost of all as the shared bound on c_max."""
        best = self.on_slice(*self.unreported())
        own = self.trace[-1].objective_cost if self.trace else math.inf
        if best < self._shared and best < own:
            self.shared_updates += 1
        self._shared = min(self._shared, best)
        self.problem.threshold.value = min(self.problem.threshold.value, self._shared * self._factor())

    # -- polishing the best plan between slices of search ------------------------------------

    def adopt(self, path: NeedlePath, cost: float) -> None:
        """Another tree's plan, cheaper than this tree's best: polish it from now on."""
        if cost < self._polish_source()[1]:
            self._adopted = (path, cost)
            self._polish_level = 0

    def _polish_source(self) -> tuple[NeedlePath | None, float]:
        """The plan polishing works on: the cheaper of this tree's best and an adopted one."""
        own = (self.best_path, self.trace[-1].objective_cost) if self.trace else (None, math.inf)
        return self._adopted if self._adopted is not None and self._adopted[1] < own[1] else own

    def _polishing(self) -> bool:
        """Whether the search runs in slices with polishing rounds of the best plan between:
        with refinement, a best plan of positive cost, and rounds left (:meth:`_polish`)."""
        path, cost = self._polish_source()
        return (self.refine_plans and self.polish and path is not None and cost > ZERO_COST
                and self._polish_level <= MAX_ROUNDS_MORE)

    def _slice(self, ptc) -> ob.PlannerTerminationCondition:
        """``ptc`` or the end of the current slice: the next multiple of :data:`SLICE_ITERATIONS`
        of RG-RRT's iterations (so a budget in iterations gives one plan, and trees meet at the
        same counts), or :data:`SLICE_SECONDS` of another planner."""
        stats = getattr(self.inner, "stats", None)
        if stats is not None and "iterations" in stats:
            end = (stats["iterations"] // SLICE_ITERATIONS + 1) * SLICE_ITERATIONS
            return ob.PlannerTerminationCondition(lambda: ptc.eval() or stats["iterations"] >= end)
        end = time.perf_counter() + SLICE_SECONDS
        return ob.PlannerTerminationCondition(lambda: ptc.eval() or time.perf_counter() >= end)

    def _polish(self, ptc) -> bool:
        """One polishing round: the best plan refined from :func:`refine_segments.round_start`
        at the number of rounds since its last gain (more segments, then a fresh start);
        reported if it gains more than STALL_TOL. No more rounds, once that has none to give,
        until a new best."""
        best, cost = self._polish_source()
        self._polish_level += 1
        start = round_start(best, self._polish_level)
        if start is None:
            self._polish_level = MAX_ROUNDS_MORE + 1
            return False
        r = refine(self.problem, start, stop=ptc.eval)
        self.refinements.append(r)
        self.polishings += 1
        if not r.after < cost * (1.0 - STALL_TOL):
            return False
        self._polish_level = 0
        return self._accept(r.path, None, r.after, time.perf_counter() - self._t0, cost, r.time, "polish")


def max_force(prob: NeedleProblem, path: NeedlePath) -> float:
    """The plan's bottleneck force (mN/mm) by the force model."""
    return force.bottleneck_cost(path.curvature, path.length, prob.params, path.tissue)


def _reaches_insertion(prob: NeedleProblem, path) -> bool:
    """The path's last state lies in the insertion region (within its tolerance)."""
    p, _, _ = read_state(path.getState(path.getStateCount() - 1))
    return prob.region.contains(p)
