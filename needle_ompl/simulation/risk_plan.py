"""The risk objective (``--cost risk``): plans chosen, and executed, for a low CVaR of the
executed peak f_perp rather than for a low nominal bottleneck.

Planning (:func:`plan_for_risk`): Algorithm 1 with the force objective for the time budget; its
last ``CANDIDATES`` solutions within ``SLACK`` of the best nominal bottleneck are each executed
``RANK_RUNS`` times under the given noise (closed loop with local correction, the same run seeds
for every candidate, so the comparison is paired) and the one with the lowest CVaR_alpha of the
executed peak is the plan, if that lead over the best nominal plan is sure (:func:`pick`);
otherwise the best nominal plan is. The ranking's time is reported apart (``stats.ranking_time``) and is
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
SURE_LEAD = 0.9
"""A candidate replaces the best nominal plan only if its CVaR is lower in this share of
``BOOTSTRAP`` resamples of the paired runs. The candidates are often nearly alike: on eight
sphere scenes (0 2 4 5 7 11 17 19; the 2 s search's candidates, 200 held-out runs each) their
executed CVaR90 were within 0.3-6 % of each other, and the least CVaR of 16 runs picked another
than the best nominal plan on 7 of them, this rule on one (sphere 4, where the held-out runs
agree: 4.49 against 4.64 mN/mm). The held-out CVaR90 of this rule's pick was lower on 4 (sphere
5: 7.30 against 7.55; 11: 18.08 / 18.40), equal on 3 and 0.01 higher on one (sphere 17), its
median peak lower on 5 (sphere 5: 5.95 against 6.40, the plan of bottleneck 4.81 mN/mm instead
of 5.32) and equal on 3."""
BOOTSTRAP = 400
"""Resamples of the ranking runs (seeded by the planning seed)."""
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
    if its lead is sure, else the best nominal plan (module docstring, :func:`pick`). Returns a
    :class:`needle_ompl.driver.planning.PlanResult` with objective "risk" and the ranking in
    ``stats``."""
    from ..driver.planning import plan

    result = plan(scene, "force", planner, time_budget, seed, epsilon, **kw)
    pool = candidates(result)
    t0 = time.perf_counter()
    ranking = []
    chosen, lead = result.path, None
    if len(pool) > 1:
        problem = NeedleProblem(scene, "force")
        seeds = np.random.SeedSequence([seed, 1]).generate_state(RANK_RUNS)
        peaks = [executed_peaks(problem, path, u, RISK_LOOP, seeds) for path in pool]
        ranking = [{"max_force": _nominal(path, scene), "cvar": cvar(x, alpha)}
                   for path, x in zip(pool, peaks, strict=True)]
        index, lead = pick(peaks, alpha, np.random.default_rng([seed, 2]))
        chosen = pool[index]
    stats = {**result.stats, "ranking_time": time.perf_counter() - t0, "ranking": ranking,
             "ranking_runs": RANK_RUNS if ranking else 0, "ranking_lead": lead}
    return replace(result, objective="risk", path=chosen, stats=stats)


def pick(peaks: list[np.ndarray], alpha: float, rng: np.random.Generator) -> tuple[int, float | None]:
    """The chosen candidate's index, and the share of resamples in which the least-CVaR one
    leads (None when that is candidate 0): ``peaks[k]`` holds candidate k's executed peaks on the
    shared run seeds, candidate 0 is the best nominal plan. The candidate of least CVaR_alpha,
    if it is lower than candidate 0's in at least SURE_LEAD of BOOTSTRAP resamples of the runs
    (the same resampled runs for both: the comparison stays paired); else 0."""
    scores = [cvar(x, alpha) for x in peaks]
    best = int(np.argmin(scores))
    if best == 0:
        return 0, None
    runs = rng.integers(0, peaks[0].size, size=(BOOTSTRAP, peaks[0].size))
    lead = float(np.mean([cvar(peaks[best][r], alpha) < cvar(peaks[0][r], alpha) for r in runs]))
    return (best if lead >= SURE_LEAD else 0), lead


def _nominal(path: NeedlePath, scene) -> float:
    from .. import force

    return force.bottleneck_cost(path.curvature, path.length, scene.force_model, path.tissue)
