"""Rounds of refinement of one plan until they stop gaining, one round at a time.

A *pass* runs rounds of :func:`refine.refine`, each from the pass's best plan so far: a round
that gains less than :data:`refine.STALL_TOL` is followed by one from
:func:`refine_segments.round_start` at the number of rounds since the last gain (more
segments, then a fresh start), and the end of those ends the pass, as do ``max_rounds``
rounds. After the first pass, up to ``remeshes`` times in a row, a pass from the best plan
remeshed (:func:`refine_segments.remeshed`, r ceil(n / REMESH_SHARE) merges the r-th time); a
result cheaper by more than STALL_TOL replaces the plan and the count begins again.

:func:`refine_for` runs every round (``needle-ompl refine``); a pool's polishing process
(:mod:`needle_ompl.driver.polisher`) runs :class:`Rounds` one round at a time, looking for a cheaper
plan from the search between two.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Iterator

from needle_ompl.path import NeedlePath
from needle_ompl.problem import NeedleProblem

from .refine import MAX_ITERATIONS, STALL_TOL, Refinement, plan_cost, plan_valid, refine
from .refine_segments import REMESH_SHARE, remeshed, round_start

MAX_ROUNDS = 200
"""Rounds of a pass at most (a slowly converging plan gains a little each round)."""
REMESHES = 3
"""Remeshed passes in a row without a gain before the rounds end."""


class Rounds:
    """The rounds of one plan (module docstring). ``left()`` gives the seconds left (None: no
    limit; then the result depends on the input alone); ``first_level`` is the level of the
    first round (0: the plan itself; 1: more segments, for a plan just refined), ``gain_level``
    that of a round after a gain (0: the same segments again; 1: more segments at once, which
    descends faster, each round adding freedom, but may leave a gain at the same segments
    to a later round); ``stop()``, if given, ends a round early (and the rounds with it);
    ``max_iterations``: SLSQP iterations per solve of a round.

    ``best`` / ``cost`` is the cheapest valid plan any round has reached so far (``path`` and
    its cost, inf if invalid, before any); ``result`` the plan and cost the rounds end on
    (the same but for a remeshed pass's gain below STALL_TOL); ``evaluations`` the program
    evaluations so far."""

    def __init__(self, problem: NeedleProblem, path: NeedlePath,
                 left: Callable[[], float | None] = lambda: None, first_level: int = 0,
                 max_rounds: int = MAX_ROUNDS, remeshes: int = REMESHES,
                 stop: Callable[[], bool] | None = None, gain_level: int = 0,
                 max_iterations: int = MAX_ITERATIONS) -> None:
        self.problem = problem
        self.stop = stop
        self.gain_level = gain_level
        self.max_iterations = max_iterations
        self.start = path
        self.start_cost = plan_cost(problem, path)
        self.best = path
        self.cost = self.start_cost if plan_valid(problem, path) else math.inf
        self.result = (self.best, self.cost)
        self.evaluations = 0
        self.left = left
        self._steps = self._all(first_level, max_rounds, remeshes)

    def step(self) -> Refinement | None:
        """Run one round; its refinement (None once the rounds have ended)."""
        return next(self._steps, None)

    def run(self) -> Rounds:
        """Run every round left."""
        while self.step() is not None:
            pass
        return self

    def _time_left(self) -> bool:
        remaining = self.left()
        return remaining is None or remaining > 0.0

    def _all(self, first_level: int, max_rounds: int, remeshes: int) -> Iterator[Refinement]:
        best, cost = yield from self._pass(self.start, self.cost, first_level, max_rounds)
        self.result = (best, cost)
        tries = 0
        while tries < remeshes and best.tissue is None and self._time_left():
            tries += 1
            start = remeshed(best, tries * math.ceil(best.n_segments / REMESH_SHARE))
            cost_start = plan_cost(self.problem, start) if plan_valid(self.problem, start) else math.inf
            plan, c = yield from self._pass(start, cost_start, 0, max_rounds)
            if c < cost * (1.0 - STALL_TOL):  # a finite cost from a pass is a valid plan's
                best, cost, tries = plan, c, 0
                self.result = (best, cost)

    def _pass(self, path: NeedlePath, cost: float, level: int,
              max_rounds: int) -> Generator[Refinement, None, tuple[NeedlePath, float]]:
        """One pass from ``path`` (of valid cost ``cost``, inf if invalid): its best valid plan
        (``path`` if none) and cost."""
        current = path
        for _ in range(max_rounds):
            start, remaining = round_start(current, level), self.left()
            if start is None or (remaining is not None and remaining <= 0.0) or (
                    self.stop is not None and self.stop()):
                break
            r = refine(self.problem, start, remaining, max_iterations=self.max_iterations, stop=self.stop)
            self.evaluations += r.evaluations
            gained = False
            if r.after < cost and plan_valid(self.problem, r.path):  # the unimproved start may be invalid
                gained = r.after < cost * (1.0 - STALL_TOL)
                current, cost = r.path, r.after
                if cost < self.cost:
                    self.best, self.cost = current, cost
            level = self.gain_level if gained else level + 1
            yield r
        return current, cost


def refine_for(problem: NeedleProblem, path: NeedlePath, time_limit: float | None = None,
               max_rounds: int = MAX_ROUNDS, remeshes: int = REMESHES) -> Refinement:
    """Every round of ``path`` (module docstring) within ``time_limit`` seconds (None: until
    they end, the result depending on the input alone)."""
    t0 = time.perf_counter()

    def left() -> float | None:
        return None if time_limit is None else time_limit - (time.perf_counter() - t0)

    rounds = Rounds(problem, path, left, 0, max_rounds, remeshes).run()
    best, cost = rounds.result
    after = cost if best is not path else rounds.start_cost
    return Refinement(best, rounds.start_cost, after, time.perf_counter() - t0, rounds.evaluations)
