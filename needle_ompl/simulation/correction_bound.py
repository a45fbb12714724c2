"""The estimator frontier's bound: per run, offline, the cheapest correction that meets the
target from the true state at a depth the readings allow.

For one run (its needle: curvature factor, per-millimetre noise, bevel errors) and an accuracy
a (mm), :func:`run_bound` executes the plan commanded with the run's true factor, and corrects
it at most once, at one of the loop's replan depths d (every ``every`` mm):

- **from the true state**: the true tip frame, factor and bevel offset give the miss of the rest
  of the plan at the target; when it exceeds a / 2 the rest is corrected locally
  (:meth:`.local_correction.LocalCorrection._local_correction`) to the nearest point of the
  disc of radius a / 2 about the target, with the smallest bottleneck cap on the ladder
  ``BOUND_CAPS`` (steps of 2 % of the plan's bottleneck) that reaches it: the min-max
  correction;
- **with the readings' uncertainty**: d is admissible when the readings up to it know the miss
  to a: the largest standard deviation of the predicted miss under the Kalman filter over the
  run's readings (:class:`.estimator.TipFilter`, the plan as commanded up to d) is at most a.
  Readings of sd 0.5 mm know the miss of a bent plan to 0.3 mm only late, where a correction
  costs most;
- the run then executes to the end with its own noise (nobody foresees it), stopping where the
  true tip passes the target.

The run's bound at a is the least executed peak f_perp over the admissible depths, and the
uncorrected run, whose executed target error is within a (a trial within a smaller accuracy
counts for the larger ones too); None when none is. It is the cheapest
single correction in hindsight, with perfect knowledge of the state at that depth: a
controller that corrects once, from readings that know the miss no better, cannot spend less
on this run, except by a correction that happens to suit noise still to come. It is not a proof
for every controller: one that corrects several times, each a part, spreads its bending
differently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..path import NeedlePath
from ..problem import NeedleProblem
from .controller import LOCAL_REPLAN_EVERY, Controller, Loop, Replan
from .needle import Uncertainty
from .outcome import outcome
from .plant import SimulatedNeedle, run_streams
from .run import drive

BOUND_CAPS = tuple(1.0 + 0.02 * k for k in range(101)) + (math.inf,)
"""Bottleneck caps (x the plan's) the bound's correction climbs: 1 to 3 in steps of 0.02."""
AIM_SHARE = 0.5
"""The bound's correction aims at the disc of radius AIM_SHARE x a about the target (the rest
of the accuracy is left to the noise still to come)."""


class _OneCorrection(Controller):
    """The plan commanded with the true factor; at ``at`` mm one correction from the true state
    toward the disc of radius ``aim`` about the target; with ``at`` None no correction, and the
    readings' miss sd recorded every ``every`` mm."""

    def __init__(self, needle: SimulatedNeedle, problem: NeedleProblem, plan: NeedlePath,
                 u: Uncertainty, at: float | None, aim: float, every: float,
                 rng: np.random.Generator) -> None:
        super().__init__(problem, plan, u, Loop(at or every, local=True, estimator="filter"), rng)
        self.needle, self.aim, self.at = needle, aim, at
        self.factor = needle.factor
        self.miss_sd: dict[float, float] = {}
        """Per replan depth (mm): the largest sd (mm) of the predicted miss under the filter over
        the readings (the truth has not replaced them yet)."""

    def _commanded_factor(self) -> float:
        return self.needle.factor

    def observe(self, reading, *, fresh: bool = False) -> None:
        super().observe(reading, fresh=fresh)
        self.factor = self.needle.factor

    def _truth(self) -> None:
        n = self.needle
        self.filter.assume(n.p, n.R, n.factor, n.phi_true - n.phi_cmd)
        self.pb, self.Rb, self.factor = n.p.copy(), n.R.copy(), n.factor

    def _update_estimate(self) -> bool:
        self._truth()
        return False

    def _replan(self) -> None:
        _, S, _ = self._predicted_miss(self.filter.R)  # what the readings know, before the truth
        self.miss_sd[self.depth] = math.sqrt(max(float(np.linalg.eigvalsh(S)[-1]), 0.0))
        if self.at is None:
            return
        self.next_replan = math.inf
        planned = (self.pb, self.Rb)
        self._truth()
        m, _, Re = self._predicted_miss(self.filter.R)
        size = float(np.linalg.norm(m))
        if size <= self.aim:
            self.replans.append(Replan(self.depth, 0.0, "on plan"))
            return
        aim_at = self.target + Re[:, :2] @ (m * (self.aim / size))
        local = self._local_correction(self.pb, self.Rb, planned, aim_at, BOUND_CAPS)
        if local is not None and local[1]:
            self._adopt(local[0], 0.0, "corrected")
        else:
            self.replans.append(Replan(self.depth, 0.0, "kept"))


@dataclass(frozen=True)
class Trial:
    """One execution of the bound's search: correction depth (None: uncorrected), outcome,
    executed peak f_perp (mN/mm) and target error (mm), and the readings' miss sd per replan
    depth up to the correction."""

    at: float | None
    aim: float
    outcome: str
    peak: float
    error: float
    miss_sd: dict[float, float]


def trial(problem: NeedleProblem, plan: NeedlePath, u: Uncertainty, seed: int, at: float | None,
          aim: float, every: float = LOCAL_REPLAN_EVERY) -> Trial:
    """Run ``seed``'s needle through :class:`_OneCorrection`: corrected at ``at`` mm toward the
    disc of radius ``aim``, or (``at`` None) uncorrected."""
    streams = run_streams(seed)
    needle = SimulatedNeedle(problem.scene, plan.start_position, plan.start_rotation, u, streams.needle,
                             streams.sensor)
    ctl = _OneCorrection(needle, problem, plan, u, at, aim, every, streams.replanner)
    drive(ctl, needle)
    _, m = outcome(problem, needle.path(), shear=False)
    result = ctl.replans[0].outcome if at is not None and ctl.replans else "uncorrected"
    return Trial(at, aim, result, float(m["peak_force"]), float(m["target_error"]), ctl.miss_sd)


def run_bound(problem: NeedleProblem, plan: NeedlePath, u: Uncertainty, seed: int,
              accuracies: tuple[float, ...], every: float = LOCAL_REPLAN_EVERY) -> dict[float, float | None]:
    """The run's bound (module docstring) at each accuracy a: the least executed peak (mN/mm)
    of a single correction, admissible and within a, or of no correction within a; None when
    none is within a. A trial that meets a smaller accuracy counts for the larger ones too."""
    plain = trial(problem, plan, u, seed, None, math.inf, every)  # also the readings' sd per depth
    out: dict[float, float | None] = {}
    best = None
    for a in sorted(accuracies):  # what meets a smaller accuracy meets a larger one
        if plain.error <= a and (best is None or plain.peak < best):
            best = plain.peak
        for d, sd in plain.miss_sd.items():
            if sd > a:
                continue
            t = trial(problem, plan, u, seed, d, AIM_SHARE * a, every)
            if t.error <= a and (best is None or t.peak < best):
                best = t.peak
        out[a] = best
    return out
