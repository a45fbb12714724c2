"""The closed loop's decisions (:class:`Controller`): tip readings in, commands out.

The controller never sees the needle: it commands steps of at most ``STEP`` mm (ending on the
0.5 mm grid of depth, at arc ends and at replan depths) and, after each executed step, takes one
tip reading (position and tangent, scene mm). Every ``replan_every`` mm it updates its estimate f
of the curvature factor and of the tip frame (:mod:`.sensing`), and commands kappa / f for a
planned kappa; if the tip lies on the plan (within ``ON_PLAN`` mm and rad of the dead-reckoned
frame) the plan stands; otherwise, with ``Loop.local``, the rest of the plan is corrected locally
from the estimate (:mod:`.correction`: the smallest force-weighted change of its arcs that meets
the target), and where that fails (or without ``local``) the replanner connects the estimate to
its tree (:mod:`.replanner`); if it finds nothing within ``replan_time`` s the previous plan is
kept. When the plan is used up the controller estimates the tip once more and, while the target
lies ahead of that estimate (by more than ``STOP_AHEAD``), continues the last arc by at most STEP
mm at a time (at most ``EXTEND`` mm in all), stopping where the estimated tip passes the target;
open loop the estimate is the dead-reckoned plan, so the needle stops at the plan's end.

What executes the commands is the caller's: :func:`.run.simulate` drives the controller with the
simulated needle and sensor (:mod:`.plant`), ``needle-ompl steer`` with a live OpenIGTLink
stream (:mod:`needle_ompl.live.session`); on the same readings both give the same commands.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .. import force
from ..path import NeedlePath
from ..problem import NeedleProblem
from ..world.collision import CHECK_SPACING
from . import defaults
from .arcs import Arc, arc_apply, arcs_of_path, bevel_angle, same_angle
from .correction import PIECE, pieces
from .estimator import TipFilter
from .local_correction import LocalCorrection
from .needle import Uncertainty
from .replanner import Prefix, Replanner
from .sensing import WINDOW, angle_between, fit_factor, fit_tip, model_sd, trace

STEP = 0.5
"""Longest tip step (mm)."""
ON_PLAN = 1e-4
"""mm and rad: an estimate this close to the dead-reckoned frame needs no replan (readings are
float32, as OpenIGTLink carries them: 7.6e-6 mm at 100 mm)."""
EXTEND = 10.0
"""mm the last arc may continue past the plan's end while the tip still approaches the target."""
MIN_REMAINING = STEP
"""mm: with less of the plan left, no replan starts."""
LOCAL_REPLAN_EVERY = defaults.REPLAN_EVERY["local"]
"""mm between replans of a locally correcting loop: each correction spends force, so fewer
trade accuracy for force (the README's risk-accuracy frontier, ``scripts/bench_risk.py``)."""
LOCAL_GROW_LIMIT = 100
"""Tree extensions of a locally correcting loop's fallback replan (counted, not timed: the same
seed gives the same run on any machine, whatever its load; about 10 ms); when they find no
connection the previous plan is kept. A longer search (2000 extensions) after a failed short
one connected in 7 of 348 cases (the lung phantom, the chest CT, the default scene and three
sphere scenes, 100 runs each), left CVaR90 and the target error as they were, and took a
third to a half of the loop's time."""
STOP_AHEAD = 1e-3
"""mm: the insertion stops when the target lies less than this ahead of the estimated tip."""
SURE = 1.0
"""With the filter (``Loop.estimator``): a replan corrects only the part of the predicted miss
beyond SURE standard deviations of its uncertainty (Mahalanobis), none when it is within. A
correction is cheapest early (a miss e corrected over the L mm left costs about e mu f_c / L
of f_perp), so waiting for certainty costs force too: on four sphere risk plans, the lung
phantom and the chest CT (24 paired runs each, the risk study's noise) SURE 1 with HEDGE 0.5
kept every scene's median peak within max(1.3 x, +0.5 mN/mm) of its plan's bottleneck,
SURE 2 with HEDGE 1 missed on sphere 4 (3.63 against 3.29 mN/mm), SURE 3 by more (3.91)."""
AIM = 0.3
"""mm: with the filter, a replan leaves a predicted miss this small (every correction costs
force, the later the more per mm of miss; on four sphere scenes x 12 paired runs, 0.3 instead
of 0 lowered the median executed peak by up to 0.5 mN/mm for a median target error of 0.3 mm
instead of 0.2)."""
HEDGE = 0.5
"""With the filter: commands divide the planned curvature by the factor estimate plus HEDGE of
its sd (:meth:`Controller._commanded_factor`). Bending less than planned protects the loaded
base from a needle that bends more than the estimate says, but a needle that bends less leaves
a miss to correct later; on the scenes of ``SURE``, with SURE 1, HEDGE 0 missed the limit on
spheres 0 and 4 (5.35 against 5.27 mN/mm, 3.30 against 3.29), HEDGE 1 on sphere 4 (3.55),
HEDGE 0.5 on none."""
SMALL_MISS = 1.0
"""mm: with the filter, a predicted miss no larger (the issue's q90 accuracy) is corrected only
where that keeps every piece within ``SMALL_MISS_CAPS`` of the plan's own bottleneck; otherwise
it is left. A small miss late costs the most: 0.07 mm corrected 7 mm before the target bends the
last pieces by about 2 e / L^2 = 0.003 /mm, some 0.7 mN/mm under their load, and a miss left
at 0.5 mm that grows to 0.6 is then corrected later still. On the 26 risk plans of a
``scripts/bench_risk.py`` run (24 sphere scenes, the lung phantom, the chest CT; 20 paired runs
each; the correction's earlier linear loads, the first cap only) the median peak exceeded the
limit max(1.3 x, +0.5 mN/mm) of the plan's bottleneck on 9 scenes without this rule, on 5 with
0.5 mm, 4 with 0.7 or 0.85, 2 with 1.0 and 1 with 1.2; the target error median / q90 over all
runs 0.25 / 0.39, 0.27 / 0.41, 0.28 / 0.52-0.59, 0.28 / 0.61 and 0.30 / 0.75 mm, the worst
scene's median 0.34-0.48 mm up to 1.0 and 0.72 at 1.2."""
SMALL_MISS_CAPS = (1.0, 1.05)
"""The caps (x the plan's bottleneck) within which a small miss (``SMALL_MISS``) is corrected.
The correction's loads are the force model's (:func:`.correction.loads`), so a cap of 1 is the
plan's own bottleneck, which a plan that presses it along most of its shaft leaves almost no
room under; 1.05 lets a small miss bend the rest a little more. On the 26 risk plans of
``SMALL_MISS`` (runs 20-59, not those of the bench) (1, 1.05) instead of (1,) gave a target error
median / q90 of 0.29 / 0.67 mm instead of 0.33 / 0.76, the worst scene's median 0.38 instead of
0.49, and every scene's median peak within the limit with either."""
ESTIMATORS = ("window", "filter")


@dataclass(frozen=True)
class Loop:
    """How the controller runs: replan every ``replan_every`` mm within ``replan_time`` s,
    or not at all (``open_loop``)."""

    replan_every: float = 2.0
    replan_time: float = 0.1
    open_loop: bool = False
    local: bool = False
    """Correct the rest of the plan locally (:mod:`.correction`) before searching the tree."""
    estimator: str | None = None
    """How the tip and factor are estimated: "window" (a Gauss-Newton step on the factor and a
    fit of the last WINDOW mm per replan, :mod:`.sensing`; the plan stands when the estimate is
    on it) or "filter" (:class:`.estimator.TipFilter` over every reading; a replan corrects only
    the part of the predicted miss the estimate is sure of, ``SURE``); None: the filter with
    ``local``, the window without."""

    @property
    def estimate(self) -> str:
        """The estimator this loop uses (``estimator`` or its default)."""
        return self.estimator or ("filter" if self.local else "window")


@dataclass
class Replan:
    """One replan: insertion depth (mm), wall time (s), outcome: "on plan" (no sure miss),
    "corrected" (locally), "new" (a tree connection) or "kept" (the previous plan kept: no
    connection found, or with the filter a small miss left, ``SMALL_MISS``)."""

    depth: float
    time: float
    outcome: str
    cost: float | None = None


@dataclass(frozen=True)
class Command:
    """One control step: advance the needle to insertion depth ``depth`` (mm, absolute) along an
    arc of commanded curvature ``kappa`` (1/mm) with the bevel at angle ``phi`` (rad, absolute,
    in the frame of the insertion pose carried along the needle); ``seq`` counts the
    controller's steps from 1."""

    seq: int
    depth: float
    kappa: float
    phi: float


Reading = tuple[np.ndarray, np.ndarray]
"""A tip reading: position (mm) and unit tangent, scene frame."""


class Controller(LocalCorrection):
    """One insertion's decisions (module docstring): :meth:`command` gives the next step (None
    when the insertion is over), :meth:`observe` takes the tip reading after it was executed.
    ``u`` is the noise the controller is told of (its weights), ``rng`` the replanner's
    generator."""

    def __init__(self, problem: NeedleProblem, plan: NeedlePath, u: Uncertainty, loop: Loop,
                 rng: np.random.Generator) -> None:
        self.problem, self.plan, self.u, self.loop = problem, plan, u, loop
        self.scene = problem.scene
        if loop.estimate not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {loop.estimator!r}")
        self.replanner = None if loop.open_loop else Replanner(problem, plan, rng)
        self.filter = (TipFilter(plan.start_position, plan.start_rotation, u)
                       if loop.estimate == "filter" and not loop.open_loop else None)
        self.pb, self.Rb = plan.start_position.copy(), plan.start_rotation.copy()
        self.arcs: list[Arc] = arcs_of_path(plan)
        self.left = self.arcs[0].length if self.arcs else 0.0
        self.started = False
        self.last_arc = self.arcs[0] if self.arcs else Arc(0.0, 0.0, None)
        self.extended = 0.0
        self.prefix = Prefix()
        self.readings: list[Reading] = [(self.pb.copy(), self.Rb[:, 2].copy())]
        self.commanded: list[tuple[float, float, float]] = []
        self.replans: list[Replan] = []
        self.phi_cmd = 0.0
        self.factor = 1.0
        self.weight = (max(u.sensor_sd, 1e-9) / model_sd(self.scene.needle.kappa_max, u.kappa_noise,
                                                         u.phi_sd)) ** 2
        self.depth = 0.0
        self.next_replan = loop.replan_every
        P = problem.params
        self.uniform_tissue = (P.mu_rot, P.mu_norot, P.f_c)
        """(mu_rot, mu_norot, f_c) the controller assumes where the tissue is uniform; in a
        tissue field, that at the middle of each commanded step."""
        self.plan_cost = force.bottleneck_cost(plan.curvature, plan.length, problem.params, plan.tissue)
        """The plan's nominal bottleneck (mN/mm), the unit of the local correction's caps."""
        self.target = self.scene.target.copy()
        """Where the insertion goes: the scene's target, or where a live target moved to."""
        self.aimed = self.target.copy()
        """The target the arcs still to execute were made for."""
        self.pending: tuple[Command, float, tuple[float, float, float]] | None = None
        """The step commanded and not yet observed: the command, its length, its tissue."""
        self.done = False
        self.miss_size = math.inf
        """mm: the filter's predicted miss at the last replan."""
        self.stopped: str | None = None
        """Why the controller stopped before the insertion was over (an unsafe step), or None."""

    @property
    def limit(self) -> float:
        """mm: the deepest insertion the controller may command (the plan plus ``EXTEND``)."""
        return min(self.scene.needle.max_length, self.plan.total_length + EXTEND)

    def command(self) -> Command | None:
        """The next step, or None when the insertion is over (``stopped`` says why when it
        ended on a step that is not safe, :meth:`_unsafe`); asked again before the step is
        observed, the same step."""
        if self.pending is not None:
            return self.pending[0]
        if self.done or self.depth >= self.scene.needle.max_length - 1e-9:
            self.done = True
            return None
        arc = self._current_arc()
        if arc is None:
            self.done = True
            return None
        grid = (math.floor(self.depth / STEP + 1e-9) + 1) * STEP
        ell = min(self.left, grid - self.depth, self.scene.needle.max_length - self.depth)
        if self.replanner is not None:
            ell = min(ell, self.next_replan - self.depth)
        k_cmd = min(arc.kappa / self._commanded_factor(), self.scene.needle.kappa_max)
        if self.problem.tissue is None:
            tissue = self.uniform_tissue
        else:
            mid, _ = arc_apply(self.pb, self.Rb, k_cmd * self.factor, self.phi_cmd, ell / 2.0)
            tissue = tuple(float(x) for x in self.problem.tissue.values(mid[None, :])[0])
        cmd = Command(len(self.commanded) + 1, self.depth + ell, k_cmd, self.phi_cmd)
        self.stopped = self._unsafe(cmd)
        if self.stopped is not None:
            self.done = True
            return None
        self.pending = (cmd, ell, tissue)
        return cmd

    def _unsafe(self, cmd: Command) -> str | None:
        """Why ``cmd`` must not be commanded: past the plan's length plus the extension, or its
        predicted shaft (from the estimate) crossing an obstacle; None: safe."""
        if cmd.depth > self.limit + 1e-9:
            return (f"command to depth {cmd.depth:.2f} mm is past the plan's length plus its extension "
                    f"({self.limit:.2f} mm)")
        radius = self.scene.needle.diameter / 2.0
        if not self.problem.world.arc_free(self.pb, self.Rb, cmd.kappa * self.factor, cmd.phi,
                                           cmd.depth - self.depth, radius, CHECK_SPACING):
            return f"the predicted shaft of the step to {cmd.depth:.2f} mm crosses an obstacle"
        return None

    def _commanded_factor(self) -> float:
        """The factor a planned curvature is divided by: the estimate, with the filter raised by
        HEDGE of its sd (an unsure factor bends less than planned rather than more: a shortfall
        is a miss that later, less loaded pieces correct; an excess is f_perp where it is)."""
        if self.filter is None:
            return self.factor
        return self.factor + HEDGE * self.filter.factor_sd

    def move_target(self, position: np.ndarray) -> None:
        """The target moved (RAS mm): the next replans correct locally toward it (the tree is
        rooted at the scene's target, so it is searched only while the target is there)."""
        self.target = np.asarray(position, float).copy()

    def observe(self, reading: Reading, *, fresh: bool = False) -> None:
        """The pending step was executed and the tip read: advance the belief, then replan when
        the replan depth is reached (``fresh``: now, after the readings were lost for a while)."""
        if self.pending is None:
            raise RuntimeError("observe() without a commanded step")
        cmd, ell, tissue = self.pending
        self.pending = None
        self.pb, self.Rb = arc_apply(self.pb, self.Rb, cmd.kappa * self.factor, cmd.phi, ell)
        self.prefix.add(cmd.kappa, ell, tissue)
        self.commanded.append((cmd.kappa, cmd.phi, ell))
        self.readings.append(reading)
        if self.filter is not None:  # the next commands use the factor as it is now known
            self.filter.observe(cmd.kappa, cmd.phi, ell, *reading)
            self.factor = self.filter.factor
        self.depth = cmd.depth
        self.left -= ell
        if self.left <= 1e-9:
            self.arcs = self.arcs[1:]
            self.started = False
            self.left = self.arcs[0].length if self.arcs else 0.0
        if fresh and self.replanner is not None:
            self.next_replan = self.depth
        if self.replanner is not None and self.depth >= self.next_replan - 1e-9:
            self.next_replan += self.loop.replan_every
            if self._remaining() >= MIN_REMAINING:
                self._replan()

    def remaining_arcs(self) -> list[tuple[float, float, float]]:
        """The rest of the plan from the estimate: (commanded kappa x factor, bevel angle,
        length) per arc; the first is what is left of the current one."""
        out: list[tuple[float, float, float]] = []
        R, phi, started = self.Rb, self.phi_cmd, self.started
        p = self.pb
        for j, a in enumerate(self.arcs):
            length = self.left if j == 0 else a.length
            if not (j == 0 and started) and a.bend is not None and a.kappa > 0.0:
                b = bevel_angle(a.bend, R)
                phi = phi if same_angle(b, phi) else b
            k = min(a.kappa / self.factor, self.scene.needle.kappa_max) * self.factor
            out.append((k, phi, length))
            p, R = arc_apply(p, R, k, phi, length)
        return out

    def _remaining(self) -> float:
        return self.left + sum(a.length for a in self.arcs[1:])

    def _current_arc(self) -> Arc | None:
        """The arc to execute next; past the plan's end, the last arc continued (at most EXTEND
        mm, STEP at a time) while the estimated tip still approaches the target; None when the
        insertion is over."""
        if not self.arcs:
            if self.replanner is not None:
                self._update_estimate()
            ahead = float(self.Rb[:, 2] @ (self.target - self.pb))
            if self.extended >= EXTEND - 1e-9 or ahead <= STOP_AHEAD:
                return None
            ell = min(STEP, ahead, EXTEND - self.extended)
            self.arcs, self.started, self.left = [Arc(self.last_arc.kappa, ell, None)], True, ell
            self.extended += ell
        arc = self.arcs[0]
        self.last_arc = arc
        if not self.started:
            if arc.bend is not None and arc.kappa > 0.0:
                phi = bevel_angle(arc.bend, self.Rb)
                if not same_angle(phi, self.phi_cmd):
                    self.phi_cmd = phi
            self.started = True
        return arc

    def _update_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Estimate the curvature factor and the tip frame from the readings so far; whether
        the estimate lies on the dead-reckoned frame (ON_PLAN)."""
        if self.filter is not None:
            pe, Re, self.factor = self.filter.p.copy(), self.filter.R.copy(), self.filter.factor
            return self._adopt_estimate(pe, Re)
        steps = np.array(self.commanded)
        self.factor = fit_factor(self.factor, steps, np.array([r[0] for r in self.readings[1:]]),
                                 self.plan.start_position, self.plan.start_rotation, self.u.sensor_sd)
        pe, Re = _estimate(steps, self.readings, self.factor, self.plan, self.weight)
        return self._adopt_estimate(pe, Re)

    def _adopt_estimate(self, pe: np.ndarray, Re: np.ndarray) -> bool:
        """Whether the estimate lies on the dead-reckoned frame (within ON_PLAN in position and
        tangent); if it does the dead-reckoned frame stands (the readings cannot tell them apart,
        and its roll is exact where the estimate's carries the readings' float32 rounding), else
        the estimate replaces it."""
        if (np.linalg.norm(pe - self.pb) <= ON_PLAN
                and angle_between(Re[:, 2], self.Rb[:, 2]) <= ON_PLAN):
            return True
        self.pb, self.Rb = pe, Re
        return False

    def _predicted_miss(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The filter's predicted miss of the rest of the plan (its pieces in frame ``R``) at the
        target, the miss's covariance and the predicted end frame (:meth:`.TipFilter.miss`)."""
        b, ell = pieces(self.arcs, self.left, self.phi_cmd, self.started, R, bevel_angle)
        current = max(1, math.ceil(self.left / PIECE - 1e-9)) if self.started else 0
        m, S, (_, Re) = self.filter.miss(b, ell, current, self.target)
        return m, S, Re

    def _sure_target(self) -> tuple[bool, np.ndarray]:
        """Whether the filter is sure the rest of the plan misses the target (by more than SURE
        standard deviations of the predicted miss), and the point to aim at: the target moved
        across the predicted end tangent by the unsure part of the miss (SURE sigmas along it)."""
        m, S, Re = self._predicted_miss(self.Rb)
        d = math.sqrt(float(m @ np.linalg.solve(S + 1e-12 * np.eye(2), m)))
        self.miss_size = float(np.linalg.norm(m))  # for SMALL_MISS
        keep = max(SURE / d, AIM / max(float(np.linalg.norm(m)), 1e-12)) if d > 0.0 else 1.0
        if keep >= 1.0:
            return False, self.target
        return True, self.target + Re[:, :2] @ (keep * m)

    def _adopt(self, arcs: list[Arc], t0: float, outcome: str) -> None:
        self.arcs, self.started, self.left = arcs, False, arcs[0].length
        self.aimed = self.target.copy()
        self.replans.append(Replan(self.depth, time.perf_counter() - t0, outcome))

    def _replan(self) -> None:
        """Estimate factor and tip; keep the plan if the tip is on it (with the filter: if the
        miss is not sure, or small and not correctable within the plan's bottleneck,
        ``SMALL_MISS``), else correct it locally (``Loop.local``) or replan from the estimate."""
        t0 = time.perf_counter()
        planned = (self.pb, self.Rb)
        moved = not np.array_equal(self.target, self.scene.target)
        on_plan, target = self._update_estimate(), self.target
        if self.filter is not None:
            sure, target = self._sure_target()
            on_plan = not sure
        if on_plan and np.array_equal(self.aimed, self.target):
            self.replans.append(Replan(self.depth, time.perf_counter() - t0, "on plan"))
            return
        pe, Re = self.pb, self.Rb
        if self.filter is not None and not moved and self.miss_size <= SMALL_MISS:
            local = self._local_correction(pe, Re, planned, target, SMALL_MISS_CAPS)
            if local is not None and local[1]:
                self._adopt(local[0], t0, "corrected")
            else:
                self.replans.append(Replan(self.depth, time.perf_counter() - t0, "kept"))
            return
        local = self._local_correction(pe, Re, planned, target) if self.loop.local or moved else None
        if local is not None and local[1]:
            self._adopt(local[0], t0, "corrected")
            return
        if moved:  # the tree leads to where the target was
            found = None
        elif self.loop.local:  # bounded by extensions alone (reproducible)
            found = self.replanner.replan(pe, Re, self.prefix, self.factor, math.inf, LOCAL_GROW_LIMIT)
        else:
            budget = self.loop.replan_time - (time.perf_counter() - t0)
            found = self.replanner.replan(pe, Re, self.prefix, self.factor, budget)
        if found is None:
            if local is not None:  # no connection: the partial correction is the best there is
                self._adopt(local[0], t0, "corrected")
            else:
                self.replans.append(Replan(self.depth, time.perf_counter() - t0, "kept"))
            return
        self.arcs, cost = found
        self.started, self.left = False, self.arcs[0].length
        self.replans.append(Replan(self.depth, time.perf_counter() - t0, "new", cost))


def _estimate(steps: np.ndarray, readings, factor: float, plan: NeedlePath, weight: float):
    """The tip frame from the chain of the commanded ``steps`` (N, 3) and the readings of the
    last WINDOW mm (:func:`.sensing.fit_tip`)."""
    k, phi, ell = (np.ascontiguousarray(steps[:, c]) for c in range(3))
    chain, R_chain = trace(k, phi, ell, factor, plan.start_position, plan.start_rotation)
    m, total = 0, 0.0
    while m < len(steps) and total + ell[-1 - m] <= WINDOW + 1e-9:
        total += ell[-1 - m]
        m += 1
    m = max(m, 1)
    points = np.vstack([plan.start_position[None, :], chain])[-(m + 1):]
    return fit_tip(points, R_chain, readings[-(m + 1):], m == len(steps), weight)
