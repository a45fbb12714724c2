"""A pool's polisher: one process that refines the cheapest plan of any search tree, round
after round, while the trees search (:mod:`needle_ompl.driver.tree_pool`).

With one tree, search and polishing share a core: a polishing round of the best plan runs
between two slices of some 0.1 s of search, so a plan's chain of rounds (each 10-200 ms)
advances one round per slice. The polisher runs the chain back to back on a core of its
own: the rounds of :class:`refine_rounds.Rounds` (more segments, fresh starts, remeshed
passes) from the cheapest plan so far, starting again from a search tree's plan whenever one
is cheaper than its own best. Every round that lowers its best by more than STALL_TOL is
reported as a trace entry (its cost before and after; no c_max: the polisher prunes nothing)
and lowers the shared c_max.

With a budget in seconds the trees' plans arrive through the shared :class:`PlanSlot` and
the polisher never waits; with a budget in iterations it meets the trees at every slice, is
told the cheapest plan, and runs one round before the next meeting, so the same seed gives
the same plan.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from ..path import NeedlePath
from ..planners.bottleneck import TraceEntry, max_force
from ..planners.refine import STALL_TOL, ZERO_COST
from ..planners.refine_rounds import Rounds
from ..problem import NeedleProblem
from .tree_pool import TreeLink

ROUND_ITERATIONS = 20
"""SLSQP iterations per solve of a polisher's round (refinement's own limit is 100): a long
solve is cut into several rounds, each reported and the next started from it with more
segments, so the polisher's chain reaches a given cost sooner (on 14 sphere scenes x 3
seeds, median time to 1.05 x the 60-s cost 0.21 s against 0.29 s with 100; the same cost at
2 s)."""
IDLE_SECONDS = 0.001
"""How long the polisher sleeps between two looks at the slot once its rounds have ended."""


class Polisher:
    """The polishing rounds of the cheapest plan offered so far, and what they reported."""

    def __init__(self, problem: NeedleProblem, clock: float, over: Callable[[], bool],
                 left: Callable[[], float | None]) -> None:
        self.problem = problem
        self.clock = clock
        self.over = over
        self.left = left
        self.rounds: Rounds | None = None
        self.cost = math.inf
        """The cheapest cost offered or reached."""
        self.entries: list[TraceEntry] = []
        self.paths: list[NeedlePath] = []
        self.refine_times: list[float] = []

    def offer(self, path: NeedlePath, cost: float) -> None:
        """A plan of ``cost``: polished from now on if cheaper than the best so far by more
        than STALL_TOL (its first round adds segments: the plan is a refined one)."""
        if cost < self.cost * (1.0 - STALL_TOL) and cost > ZERO_COST:
            self.rounds = Rounds(self.problem, path, self.left, first_level=1, stop=self.over,
                                 gain_level=1, max_iterations=ROUND_ITERATIONS)
            self.cost = cost

    def step(self) -> bool:
        """One round; whether one ran. A gain beyond STALL_TOL becomes a trace entry."""
        if self.rounds is None:
            return False
        r = self.rounds.step()
        if r is None:
            self.rounds = None
            return False
        self.refine_times.append(r.time)
        if self.rounds.cost < self.cost * (1.0 - STALL_TOL):
            path, cost = self.rounds.best, self.rounds.cost
            self.entries.append(TraceEntry(time.perf_counter() - self.clock,
                                           max_force(self.problem, path), path.total_length,
                                           math.inf, cost, self.cost, r.time, "polisher"))
            self.paths.append(path)
            self.cost = cost
        return True

    def unreported(self) -> tuple[list[TraceEntry], list[NeedlePath]]:
        """The rounds' entries and plans not yet handed over (from now on counted as handed)."""
        out = self.entries, self.paths
        self.entries, self.paths = [], []
        return out

    def summary(self) -> dict[str, Any]:
        """The polisher's statistics, keyed like a search tree's (``stats["trees"]``)."""
        return {"role": "polisher", "first_solution_time": None, "first_solution": None,
                "refinements": len(self.refine_times), "polishings": len(self.refine_times),
                "refine_time": sum(self.refine_times), "iterations": 0,
                "best_cost": None if math.isinf(self.cost) else self.cost}


def run_polisher(problem: NeedleProblem, link: TreeLink, clock: float, deadline: float | None,
                 interrupted: Callable[[], bool]) -> None:
    """The polisher's life in a pool (module docstring), its budget starting at ``clock``:
    with a budget in seconds until ``deadline`` (perf_counter time), tree 0's stop signal or
    ``interrupted()``; in lockstep (``deadline`` None) until tree 0 says stop. Then its
    summary by ``link.done``."""

    def over() -> bool:
        if deadline is None:
            return interrupted()
        return interrupted() or bool(link.shared.stop.value) or time.perf_counter() >= deadline

    def left() -> float | None:
        if deadline is None:
            return None
        return 0.0 if over() else deadline - time.perf_counter()

    polisher = Polisher(problem, clock, over, left)
    if link.lockstep:
        while True:
            best = link.barrier(*polisher.unreported())
            if link.stop:
                break
            if link.plan is not None:
                polisher.offer(link.plan, best)
            polisher.step()
    else:
        version = 0.0
        while not over():
            version, offered = link.shared.slot.take(version)
            if offered is not None:
                polisher.offer(*offered)
            if polisher.step():
                if polisher.entries:
                    link.barrier(*polisher.unreported())
            else:
                time.sleep(IDLE_SECONDS)
    link.done(*polisher.unreported(), polisher.summary())
