"""One simulated insertion, open or closed loop (:func:`simulate`).

The tip advances in steps of at most ``STEP`` mm (ending on the 0.5 mm grid of depth, at arc
ends and at replan depths), applying the current arc with the run's true curvature and bevel
angle (:mod:`.needle`); follow-the-leader, the shaft is the tip's trace. After each step the
sensor reads the tip (:mod:`.sensing`). Closed loop: every ``replan_every`` mm the controller
updates its estimate f of the curvature factor and of the tip frame (:mod:`.sensing`), and
commands kappa / f for a planned kappa; if the tip lies on the plan (within ``ON_PLAN`` mm and rad of the
dead-reckoned frame) the plan stands, otherwise the replanner connects the estimate to its tree
(:mod:`.replanner`); if it finds nothing within ``replan_time`` s the previous plan is kept.
When the plan is used up and the tip still approaches the target, the last arc continues (at
most ``EXTEND`` mm); the insertion ends at the tip's closest approach to the target, or at
max_length. Three generators drawn from ``seed`` (needle, sensor, replanner) make a run
reproducible and give the open and closed loop of one seed the same needle and sensor noise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry import arc_apply
from ..path import NeedlePath
from ..problem import NeedleProblem
from .arcs import Arc, arcs_of_path, bevel_angle, merged_segments, same_angle
from .needle import TrueNeedle, Uncertainty
from .replanner import Prefix, Replanner
from .sensing import WINDOW, angle_between, fit_factor, fit_tip, model_sd, read_sensor, trace

STEP = 0.5
"""Longest tip step (mm)."""
ON_PLAN = 1e-6
"""mm and rad: an estimate this close to the dead-reckoned frame needs no replan."""
EXTEND = 10.0
"""mm the last arc may continue past the plan's end while the tip still approaches the target."""
MIN_REMAINING = STEP
"""mm: with less of the plan left, no replan starts."""


@dataclass(frozen=True)
class Loop:
    """How the controller runs: replan every ``replan_every`` mm within ``replan_time`` s,
    or not at all (``open_loop``)."""

    replan_every: float = 2.0
    replan_time: float = 0.1
    open_loop: bool = False


@dataclass
class Replan:
    """One replan: insertion depth (mm), wall time (s), outcome ("on plan", "new", "kept")."""

    depth: float
    time: float
    outcome: str
    cost: float | None = None


@dataclass
class Execution:
    """What one run did: the executed shaft (true segments, base -> tip), the needle's draws."""

    path: NeedlePath
    factor: float
    true_kappa_max: float
    replans: list[Replan] = field(default_factory=list)
    factor_estimate: float = 1.0
    """The controller's final estimate of ``factor`` (1 in open loop)."""


def simulate(problem: NeedleProblem, plan: NeedlePath, u: Uncertainty, loop: Loop, seed: int) -> Execution:
    """Execute ``plan`` on the problem's scene under ``u`` (see the module docstring)."""
    scene = problem.scene
    max_len = scene.needle.max_length
    g_needle, g_sensor, g_plan = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    needle = TrueNeedle(u, scene.needle.kappa_max, max_len, g_needle)
    replanner = None if loop.open_loop else Replanner(problem, plan, g_plan)
    p, R = plan.start_position.copy(), plan.start_rotation.copy()
    pb, Rb = p.copy(), R.copy()
    arcs: list[Arc] = arcs_of_path(plan)
    prefix = Prefix()
    readings = [(p.copy(), R[:, 2].copy())]
    commanded: list[tuple[float, float, float]] = []
    executed: list[tuple[float, float, float]] = []
    replans: list[Replan] = []
    phi_cmd = phi_true = 0.0
    f_est = 1.0
    weight = (max(u.sensor_sd, 1e-9) / model_sd(scene.needle.kappa_max, u.kappa_noise, u.phi_sd)) ** 2
    started = False
    left = arcs[0].length if arcs else 0.0
    depth = 0.0
    next_replan = loop.replan_every
    extending = 0.0
    last_arc = arcs[0] if arcs else Arc(0.0, 0.0, None)
    while depth < max_len - 1e-9:
        if not arcs:
            # plan used up: continue the last arc while the tip still approaches the target
            if extending >= EXTEND or not _approaching(p, R, scene.target):
                break
            arcs, started, left = [Arc(last_arc.kappa, STEP, None)], True, STEP
            extending += STEP
        arc = arcs[0]
        last_arc = arc
        if not started:
            if arc.bend is not None and arc.kappa > 0.0:
                phi = bevel_angle(arc.bend, Rb)
                if not same_angle(phi, phi_cmd):
                    phi_cmd, phi_true = phi, phi + needle.bevel_error()
            started = True
        grid = (math.floor(depth / STEP + 1e-9) + 1) * STEP
        ell = min(left, grid - depth, max_len - depth)
        if replanner is not None:
            ell = min(ell, next_replan - depth)
        k_cmd = min(arc.kappa / f_est, scene.needle.kappa_max)
        k_true = needle.curvature(k_cmd, depth)
        mid, _ = arc_apply(pb, Rb, k_cmd * f_est, phi_cmd, ell / 2.0)
        p, R = arc_apply(p, R, k_true, phi_true, ell)
        pb, Rb = arc_apply(pb, Rb, k_cmd * f_est, phi_cmd, ell)
        prefix.add(k_cmd, ell, _tissue_at(problem, mid))
        commanded.append((k_cmd, phi_cmd, ell))
        executed.append((k_true, phi_true, ell))
        readings.append(read_sensor(p, R, u.sensor_sd, g_sensor))
        depth += ell
        left -= ell
        if left <= 1e-9:
            arcs = arcs[1:]
            started = False
            left = arcs[0].length if arcs else 0.0
        if replanner is not None and depth >= next_replan - 1e-9:
            next_replan += loop.replan_every
            if left + sum(a.length for a in arcs[1:]) >= MIN_REMAINING:
                t0 = time.perf_counter()
                f_est = fit_factor(f_est, np.array(commanded), np.array([r[0] for r in readings[1:]]),
                                   plan.start_position, plan.start_rotation, u.sensor_sd)
                pe, Re = _estimate(commanded, readings, f_est, plan, weight)
                if np.linalg.norm(pe - pb) <= ON_PLAN and angle_between(Re[:, 2], Rb[:, 2]) <= ON_PLAN:
                    replans.append(Replan(depth, time.perf_counter() - t0, "on plan"))
                    continue
                pb, Rb = pe, Re
                found = replanner.replan(pb, Rb, prefix, f_est, loop.replan_time - (time.perf_counter() - t0))
                if found is not None:
                    arcs, cost = found
                    started, left = False, arcs[0].length
                    replans.append(Replan(depth, time.perf_counter() - t0, "new", cost))
                else:
                    replans.append(Replan(depth, time.perf_counter() - t0, "kept"))
    kap, phi, ell = (np.array(c) for c in zip(*executed, strict=True)) if executed else (np.zeros(0),) * 3
    path = NeedlePath(*merged_segments(kap, phi, ell), plan.start_position, plan.start_rotation)
    return Execution(path, needle.factor, needle.kappa_max, replans, f_est)


def _approaching(p: np.ndarray, R: np.ndarray, target: np.ndarray) -> bool:
    """The target lies ahead of the tip (by more than round-off)."""
    return float(R[:, 2] @ (target - p)) > 1e-6


def _tissue_at(problem: NeedleProblem, point: np.ndarray) -> tuple[float, float, float]:
    """(mu_rot, mu_norot, f_c) the controller assumes at a point of its commanded shaft."""
    if problem.tissue is None:
        P = problem.params
        return P.mu_rot, P.mu_norot, P.f_c
    return tuple(float(x) for x in problem.tissue.values(point[None, :])[0])


def _estimate(commanded, readings, factor: float, plan: NeedlePath, weight: float):
    """The tip frame from the chain and the readings of the last WINDOW mm (:func:`.sensing.fit_tip`)."""
    steps = np.array(commanded)
    k, phi, ell = (np.ascontiguousarray(steps[:, c]) for c in range(3))
    chain, R_chain = trace(k, phi, ell, factor, plan.start_position, plan.start_rotation)
    m, total = 0, 0.0
    while m < len(commanded) and total + commanded[-1 - m][2] <= WINDOW + 1e-9:
        total += commanded[-1 - m][2]
        m += 1
    m = max(m, 1)
    points = np.vstack([plan.start_position[None, :], chain])[-(m + 1):]
    return fit_tip(points, R_chain, readings[-(m + 1):], m == len(commanded), weight)
