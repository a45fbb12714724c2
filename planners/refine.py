"""Local refinement of a found plan: its arcs moved to lower the cost, the plan kept valid.

The counterpart of OMPL's ``PathSimplifier`` for this problem, and like it outside the
planner: :func:`refine` takes a plan (a NeedlePath of a :class:`NeedleProblem`) and returns a
plan at least as good. The arcs' curvatures, bend angles and lengths are the variables of the
program of :mod:`refine_chain` (the last arc follows from the others, so the plan starts
exactly on the insertion region and ends exactly at the target pose), solved by SLSQP:

    min t   subject to   t >= F_i(theta) / c0 (every bottleneck term),  g(theta) >= 0,

or min L(theta) / c0 for the length objective. A plan of fewer than :data:`MIN_SEGMENTS`
segments has its longest ones halved first (the same curve, more freedom). With the double
model a segment's type (rotating, both, non-rotating) is held fixed while solving; a segment
that ends on the edge of its band is then moved into the neighbouring band and the program
solved again, kept if cheaper. Every candidate is checked by the planner's own tests
(:func:`plan_valid`: curvature, length, the target pose, the insertion region and its cone,
bounds, the body side and collision of every arc at 0.5 mm with the planner's margin) and its
cost taken from the force model's own bottleneck routine (in heterogeneous tissue after
cutting it at the tissue's changes); a candidate that fails or is not cheaper is dropped.
:func:`refine_rounds.refine_for` repeats it with more segments until it stops gaining, then
from the plan with its segments moved. It all runs on one BLAS thread
(:mod:`blas`), so a plan refines the same on any machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from needle_ompl import force
from needle_ompl.geometry import arc_apply
from needle_ompl.path import NeedlePath
from needle_ompl.problem import NeedleProblem
from needle_ompl.world.collision import CHECK_SPACING

from .blas import one_thread
from .refine_chain import BAND_EPS, Band, ChainProgram, bands_for, both_band, types_matter
from .refine_segments import MIN_SEGMENTS, split_segments
from .slsqp import minimize_slsqp

ZERO_COST = 1e-9
"""A plan this cheap (a straight needle up to round-off, mN/mm) is left as it is."""
STRAIGHT_KAPPA = 1e-9
"""A solved curvature below this (1/mm; round-off of a straight segment) is tried as 0."""
MAX_ITERATIONS = 100
"""SLSQP iterations per solve."""
STALL = 5
STALL_TOL = 1e-5
MAX_SOLVES = 3
"""Solves per refinement that gain less than GAIN (the segment types as given, all of both
types, then types next to those of each cheaper result); a solve that gains more is free."""
GAIN = 0.01
NEAR_EDGE = 0.02
"""A segment this close (/ kappa_max) to the edge of its type's band is tried in the next."""
FTOL = 1e-8
"""SLSQP's tolerance on the scaled objective (cost / the input plan's cost)."""
FEASIBLE = -1e-4
"""Largest constraint violation of an iterate counted as feasible (the final check decides)."""


@dataclass(frozen=True)
class Refinement:
    """What one refinement did: the plan (the input if nothing better was found), the cost
    before and after (objective units: mN/mm or mm), seconds, program evaluations."""

    path: NeedlePath
    before: float
    after: float
    time: float
    evaluations: int

    @property
    def improved(self) -> bool:
        return self.after < self.before

    def to_dict(self) -> dict[str, float | int]:
        return {"before": self.before, "after": self.after, "time": self.time,
                "evaluations": self.evaluations}


def plan_cost(problem: NeedleProblem, path: NeedlePath) -> float:
    """The objective's cost of a plan: insertion length (mm) or bottleneck force (mN/mm)."""
    if problem.length_cost:
        return path.total_length
    return force.bottleneck_cost(path.curvature, path.length, problem.params, path.tissue)


def plan_valid(problem: NeedleProblem, path: NeedlePath, tolerance: float = 1e-6) -> bool:
    """The plan passes every check of :func:`plan_fault`."""
    return plan_fault(problem, path, tolerance) is None


def plan_fault(problem: NeedleProblem, path: NeedlePath, tolerance: float = 1e-6) -> str | None:
    """The first of the planner's checks a whole plan fails, None if it passes them all:
    every curvature in [0, kappa_max], lengths >= 0 and in total <= max_length; the tip at the
    target (within ``tolerance`` mm) with the scene's arrival direction or within its cone;
    the base on the insertion region, entering admissibly; every arc inside the bounds and
    the body, and collision-free at <= 0.5 mm with the tube radius plus the planner's margin."""
    s = problem.scene
    kmax = s.needle.kappa_max
    if path.n_segments == 0:
        return "the plan has no segment"
    if np.any(path.length < 0.0) or path.total_length > s.needle.max_length + 1e-9:
        return "a negative segment length or an insertion longer than max_length"
    if np.any(path.curvature < 0.0) or np.any(path.curvature > kmax * (1.0 + 1e-12)):
        return "a curvature outside [0, kappa_max]"
    frames = path.frames()
    p_end, R_end = frames[-1]
    if float(np.linalg.norm(p_end - s.target)) > tolerance:
        return "the tip is not at the target"
    axis, cos_max = problem.target_cone
    if not problem.free_target_direction:
        if float(R_end[:, 2] @ problem.target_rotation[:, 2]) < 1.0 - 1e-9:
            return "the tip does not arrive along the target direction"
    elif float(R_end[:, 2] @ axis) < cos_max - 1e-12:
        return "the tip arrives outside the target cone"
    region = problem.region
    p0, R0 = frames[0]
    if region.distance(p0) > tolerance:
        return "the base is not on the insertion region"
    if not region.admits(p0, R0[:, 2]):
        return "the needle enters outside the insertion cone"
    for i, ((p, R), k, phi, ell) in enumerate(zip(frames[:-1], path.curvature, path.bend_angle, path.length,
                                                  strict=True)):
        k, phi, ell = float(k), float(phi), float(ell)
        if not problem.in_bounds(p) or not region.inside(p):
            return f"segment {i} starts outside the bounds or the body"
        if ell > 0.0 and not region.arc_inside(p, R, k, phi, ell):
            return f"segment {i} leaves the body"
        if ell > 0.0 and not problem.world.arc_free(p, R, k, phi, ell, problem.radius, CHECK_SPACING):
            return f"segment {i} collides"
    return None if problem.in_bounds(p_end) else "the tip is outside the bounds"


@one_thread
def refine(problem: NeedleProblem, path: NeedlePath, time_limit: float | None = None,
           max_solves: int = MAX_SOLVES, max_iterations: int = MAX_ITERATIONS,
           stop: Callable[[], bool] | None = None) -> Refinement:
    """The cheapest valid plan found near ``path`` (module docstring) in at most
    ``max_solves`` solves of at most ``max_iterations`` SLSQP iterations each, stopping early
    at ``time_limit`` seconds or when ``stop()`` says so, if given (without them the result
    depends on the input alone);
    ``path`` itself when none is cheaper. A ``path`` that fails :func:`plan_valid` (one of
    OMPL's planners ends within the insertion tolerance) is replaced by any valid result."""
    t0 = time.perf_counter()
    deadline = math.inf if time_limit is None else t0 + time_limit

    def halt() -> bool:
        return time.perf_counter() >= deadline or (stop is not None and stop())

    solves = 0
    best, before = path, plan_cost(problem, path)
    cost = before if plan_valid(problem, path) else math.inf
    evaluations = 0
    if before > ZERO_COST and path.n_segments > 0:
        start = split_segments(path, MIN_SEGMENTS) if path.tissue is None else path
        tried: set[tuple[tuple[float, float], ...]] = set()
        # the plans and bands (None: the plan's own) of the programs to solve, each made when its turn comes
        queue: list[tuple[NeedlePath, list[Band] | None]] = [(start, None)]
        if types_matter(problem):  # also every segment of both types, the widest band
            queue.append((start, [both_band(problem.scene.needle.kappa_max)] * start.n_segments))
        while queue and solves < max_solves and not halt():
            plan, bands = queue.pop(0)
            if bands is not None and _key(bands) in tried:
                continue
            program = ChainProgram(problem, plan, bands)
            key = _key(program.bands)
            if key in tried:
                continue
            tried.add(key)
            program.c0 = min(cost, before)
            theta = _solve(program, halt, max_iterations)
            solves += 1  # given back below if the solve gains
            evaluations += program.evaluations
            if theta is None:
                continue
            candidate = _finished(problem, program.path_of(theta))
            valid = plan_valid(problem, candidate)
            c = plan_cost(problem, candidate)
            straight = _straightened(candidate)
            if straight is not None and plan_valid(problem, straight):
                c_straight = plan_cost(problem, straight)
                if c_straight <= c:
                    candidate, valid, c = straight, True, c_straight
            if not valid and not halt():
                # a segment that grew is sampled too sparsely: solve again sampled at its length
                again = ChainProgram(problem, candidate, _bands_of(program, candidate))
                again.c0 = program.c0
                theta = _solve(again, halt, max_iterations)
                evaluations += again.evaluations
                if theta is None:
                    continue
                program, candidate = again, _finished(problem, again.path_of(theta))
                valid = plan_valid(problem, candidate)
                c = plan_cost(problem, candidate)
            if c < cost and valid:
                if c < cost * (1.0 - GAIN):
                    solves -= 1
                best, cost = candidate, c
                if best.n_segments == program.n_seg:
                    queue = [(best, bands) for bands in _neighbour_bands(program, theta)] + queue
                elif best.tissue is None:  # a segment shrank away: go on from the plan as it is
                    queue = [(split_segments(best, MIN_SEGMENTS), None)] + queue
    after = cost if best is not path else before
    return Refinement(best, before, after, time.perf_counter() - t0, evaluations)


@one_thread
def warm(problem: NeedleProblem) -> None:
    """Load refinement's compiled kernels and SLSQP once (one iteration on a short two-arc plan
    ending at the target), so a planner's first refinement does not pay for it in its budget."""
    p, R = problem.scene.target, problem.target_rotation
    frames = [(p, R)]
    for _ in range(2):
        frames.append(arc_apply(*frames[-1], 1e-3, 0.0, -5.0))
    path = NeedlePath(np.full(2, 1e-3), np.zeros(2), np.full(2, 5.0), *frames[-1])
    program = ChainProgram(problem, path)
    program.c0 = 1.0
    _solve(program, lambda: False, 1)


def _solve(program: ChainProgram, halt: Callable[[], bool], max_iterations: int) -> np.ndarray | None:
    """SLSQP on the program from its start: of the iterates that meet the constraints g >= 0
    (the epigraph rows need not hold: an iterate's cost is its largest term), the cheapest;
    None if none does. Stops after ``max_iterations``, after :data:`STALL` feasible iterates
    that lower that cost by less than :data:`STALL_TOL` (relative), or when ``halt()``."""
    n = program.n_theta
    if n == 0:  # one arc to a fixed pose: nothing to move
        return None
    scale = program.scale
    epigraph = not program.length_objective
    values: dict[bytes, tuple[np.ndarray, np.ndarray, tuple]] = {}

    def value(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
        key = x[:n].tobytes()
        if key not in values:
            if len(values) > 16:
                values.clear()
            values[key] = program.evaluate_at(x[:n] * scale)
        return values[key]

    def fill(x: np.ndarray, c: np.ndarray) -> float:  # f(x); c(x) = [t - F, g] or g
        F, g, _ = value(x)
        if epigraph:
            c[: F.size] = x[-1] - F
            c[F.size:] = g
            return float(x[-1])
        c[:] = g
        return float(F[0])

    def fill_gradients(x: np.ndarray, grad: np.ndarray, C: np.ndarray) -> None:
        dF, dg = program.jacobians(x[:n] * scale, *value(x))
        if epigraph:
            grad[:] = 0.0
            grad[-1] = 1.0
            k = dF.shape[0]
            C[:k, :n] = -dF
            C[:k, n] = 1.0
            C[k:, :n] = dg
            C[k:, n] = 0.0
        else:
            grad[:] = dF[0]
            C[:, :] = dg

    x0 = program.theta0 / scale
    F0, g0, _ = value(x0)
    if not (np.isfinite(F0).all() and np.isfinite(g0).all()):
        return None  # a start whose terms cannot be evaluated: nothing to descend from
    if epigraph:
        x0 = np.append(x0, float(F0.max()) if F0.size else 0.0)
    bounds = program.scaled_bounds() + ([(0.0, None)] if epigraph else [])
    lower = np.array([np.nan if lo is None else lo for lo, _ in bounds])
    upper = np.array([np.nan if hi is None else hi for _, hi in bounds])
    best: dict[str, object] = {"value": np.inf, "x": None, "since": None}

    def note(x: np.ndarray) -> None:  # the cheapest feasible iterate by its true cost (max F, not t)
        F, g, _ = value(x)
        cost = (F.max() if F.size else 0.0) if epigraph else F[0]
        if not (g.size == 0 or g.min() >= FEASIBLE):
            return
        if best["since"] is not None:
            best["since"] += 1
        if cost < best["value"]:
            if best["x"] is not None and cost < best["value"] * (1.0 - STALL_TOL):
                best["since"] = 0  # counting feasible iterates from the first improvement on the start
            best.update(x=x.copy(), value=cost)

    note(x0)

    def callback(x: np.ndarray) -> bool:
        note(x)
        return (best["since"] or 0) >= STALL or halt()

    rows = (F0.size if epigraph else 0) + g0.size
    note(minimize_slsqp(fill, fill_gradients, x0, lower, upper, rows, max_iterations, FTOL, callback))
    return None if best["x"] is None else np.asarray(best["x"])[:n] * scale


def _finished(problem: NeedleProblem, path: NeedlePath) -> NeedlePath:
    """A solved plan with its empty segments dropped, cut at tissue changes if the tissue is
    heterogeneous."""
    keep = path.length > 1e-9
    if not keep.all():
        path = NeedlePath(path.curvature[keep], path.bend_angle[keep], path.length[keep],
                          path.start_position, path.start_rotation)
    return path if problem.tissue is None else problem.tissue.split(path)


def _straightened(path: NeedlePath) -> NeedlePath | None:
    """The plan with its curvatures below :data:`STRAIGHT_KAPPA` set to 0 (a straight needle
    costs exactly 0), None if it has none; it moves the tip by up to kappa L^2 / 2, so the
    caller checks it again."""
    small = (path.curvature > 0.0) & (path.curvature < STRAIGHT_KAPPA)
    if not small.any():
        return None
    return NeedlePath(np.where(small, 0.0, path.curvature), path.bend_angle, path.length,
                      path.start_position, path.start_rotation, path.tissue)


def _key(bands: list[Band]) -> tuple[tuple[float, float], ...]:
    return tuple((b.low, b.high) for b in bands)


def _bands_of(program: ChainProgram, path: NeedlePath) -> list[Band] | None:
    """The program's bands for a plan of its segments (None, the plan's own, if it lost one)."""
    return program.bands if path.n_segments == program.n_seg else None


def _neighbour_bands(program: ChainProgram, theta: np.ndarray) -> list[list[Band]]:
    """For each segment whose curvature ends within :data:`NEAR_EDGE` kappa_max of an edge
    its band shares with another, the bands with that segment moved across: the segments
    closest to their edge first (a segment the solve pinned there wants to cross), then those
    nearest the base (they carry the largest force; the typed double model only)."""
    if not program.typed:
        return []
    last, _ = program.last_arcs(theta[None, :])
    kap = np.append(theta[program.off::3], last[0, 0])[: program.n_seg]
    kmax = program.kappa_max
    out = []
    for j in range(program.n_seg - 1, -1, -1):
        k, b = kap[j], program.bands[j]
        for edge, step in ((b.low, -1.0), (b.high, 1.0)):
            if 0.0 < edge < kmax and abs(k - edge) <= NEAR_EDGE * kmax:
                moved = bands_for(np.array([edge * (1.0 + step * 10 * BAND_EPS)]), kmax, True)[0]
                bands = list(program.bands)
                bands[j] = moved
                out.append((abs(k - edge) / kmax, len(out), bands))
    return [bands for _, _, bands in sorted(out, key=lambda o: o[:2])]
