"""The risk objective (``--cost risk``): plans chosen, and executed, for a low CVaR of the
executed peak f_perp rather than for a low nominal bottleneck.

Planning (:func:`plan_for_risk`): Algorithm 1 with the force objective for the time budget; its
last ``CANDIDATES`` solutions within ``SLACK`` of the best nominal bottleneck are each executed
``RANK_RUNS`` times under the given noise (closed loop with local correction, the same run seeds
for every candidate, so the comparison is paired) and the one with the lowest CVaR_alpha of the
executed peak is the plan. The ranking's time is reported apart (``stats.ranking_time``) and is
not part of the search budget. Execution: the closed loop corrects locally
(:mod:`.correction`), every ``defaults.REPLAN_EVERY['local']`` mm (:mod:`.defaults`).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..path import NeedlePath
from ..problem import NeedleProblem
from . import defaults
from .controller import Loop
from .needle import Uncertainty
from .risk import cvar
from .run import simulate

CANDIDATES = 4
"""Most solutions of the search ranked by their executed risk."""
SLACK = 0.25
"""Candidates' nominal bottleneck is at most this fraction above the best's."""
RANK_RUNS = 16
"""Executions per candidate."""
RISK_LOOP = Loop(defaults.REPLAN_EVERY["local"], defaults.REPLAN_TIME, local=True)
"""The risk objective's closed loop (the default controller, :mod:`.defaults`)."""
DEFAULT_NOISE = Uncertainty(**defaults.NOISE)
"""Noise a risk plan is ranked under unless told otherwise (the default noise, :mod:`.defaults`)."""


def executed_peaks(problem: NeedleProblem, path: NeedlePath, u: Uncertainty, loop: Loop, seeds
                   ) -> np.ndarray:
    """Executed peak f_perp (mN/mm) of ``path`` for each run seed."""
    from .outcome import outcome

    runs = (simulate(problem, path, u, loop, int(s)) for s in seeds)
    return np.array([outcome(problem, ex.path, shear=False)[1]["peak_force"] for ex in runs])


def candidates(result) -> list[NeedlePath]:
    """The last CANDIDATES solutions within SLACK of the best nominal bottleneck, best first."""
    if not result.solutions:
        return []
    costs = [e.max_force for e in result.trace]
    best = costs[-1]
    picked = [p for p, c in zip(result.solutions[::-1], costs[::-1], strict=True) if c <= best * (1 + SLACK)]
    return picked[:CANDIDATES]


def plan_for_risk(scene, planner: str = "rgrrt", time_budget: float = 10.0, seed: int = 0,
                  epsilon: float = 1e-4, u: Uncertainty = DEFAULT_NOISE, alpha: float = 0.9, **kw):
    """Plan with the force objective, then keep the candidate of least executed CVaR_alpha
    (module docstring). Returns a :class:`needle_ompl.driver.planning.PlanResult` with objective
    "risk" and the ranking in ``stats``."""
    from ..driver.planning import plan

    result = plan(scene, "force", planner, time_budget, seed, epsilon, **kw)
    pool = candidates(result)
    t0 = time.perf_counter()
    ranking = []
    chosen = result.path
    if len(pool) > 1:
        problem = NeedleProblem(scene, "force")
        seeds = np.random.SeedSequence([seed, 1]).generate_state(RANK_RUNS)
        scores = []
        for path in pool:
            c = cvar(executed_peaks(problem, path, u, RISK_LOOP, seeds), alpha)
            scores.append(c)
            ranking.append({"max_force": _nominal(path, scene), "cvar": c})
        chosen = pool[int(np.argmin(scores))]
    stats = {**result.stats, "ranking_time": time.perf_counter() - t0, "ranking": ranking,
             "ranking_runs": RANK_RUNS if ranking else 0}
    return replace(result, objective="risk", path=chosen, stats=stats)


def _nominal(path: NeedlePath, scene) -> float:
    from .. import force

    return force.bottleneck_cost(path.curvature, path.length, scene.force_model, path.tissue)
