"""Plan one scene: build the problem, run Algorithm 1 around a planner plugin, make the plan.

Plan file (``format: needle-ompl/plan``, version 1) = a path file (so ``needle-ompl force``
reads it) plus ``solved``, ``points`` (centreline base -> tip, <= 0.5 mm apart), ``max_force``
(bottleneck cost, mN/mm), ``insertion_force`` (mN), ``shear_depth`` (mm or null), ``length``
(mm), ``entry`` (where the needle enters: ``point``, ``normal`` the inward skin normal or the
patch's / cone's axis, null without one, ``angle`` between the needle and it, rad),
``objective``, ``refine`` (whether every solution was refined), ``planner``, ``seed``,
``time_budget``, ``epsilon``, ``trace`` (one entry per improved solution: ``time``,
``max_force``, ``length``, ``c_max``, ``refinement``: the objective's cost ``before`` and
``after`` refinement and its ``time``, null when not refined), ``needle``, ``force_model``,
``scene``, ``stats`` and ``closest`` (the closest approach of the centreline to
every obstacle, nearest first: ``obstacle``, ``distance`` mm, ``depth`` mm from the insertion
point, ``point``; :mod:`needle_ompl.closest`); optionally ``tree`` (RG-RRT's search tree as
[[x0, y0, z0], [x1, y1, z1]] node-to-parent chords, mm).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import util as ou

from . import force, plugins
from .closest import closest_approaches
from .insertion import region_of
from .path import FORMAT_VERSION, PLAN_FORMAT, NeedlePath
from .problem import NeedleProblem
from .scene import Scene

POINT_SPACING = 0.5


@dataclass
class PlanResult:
    """What one planning run produced."""

    scene: Scene
    objective: str
    planner: str
    seed: int
    time_budget: float
    epsilon: float
    path: NeedlePath | None
    trace: list[Any] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False
    tree: np.ndarray | None = None
    """RG-RRT's final search tree as (M, 2, 3) node-to-parent segments (mm), when kept."""
    solutions: list[NeedlePath] = field(default_factory=list)
    """Every solution found, in order (each cheaper than the last, or as cheap and shorter);
    ``path`` is the last."""
    refine: bool = True
    """Whether every solution was refined (:mod:`needle_ompl.planners.refine`)."""

    @property
    def solved(self) -> bool:
        return self.path is not None


_OMPL_SEEDED: list[int] = []


def seed_ompl(seed: int) -> None:
    """Seed OMPL's global RNG with seed + 1 (OMPL refuses 0), once per process.

    OMPL ignores (and complains about) a second seed once sampling has started, so OMPL's own
    planners are bit-reproducible per process (each CLI run); RG-RRT takes ``seed`` directly
    and is reproducible anywhere.
    """
    if not _OMPL_SEEDED:
        ou.RNG.setSeed(int(seed) + 1)
        _OMPL_SEEDED.append(int(seed))


def plan(scene: Scene, objective: str = "force", planner: str = "rgrrt", time_budget: float = 10.0,
         seed: int = 0, epsilon: float = 1e-4, on_solution: Callable[[Any], None] | None = None,
         planner_options: dict[str, Any] | None = None, keep_tree: bool = False,
         refine: bool = True) -> PlanResult:
    """Run the bottleneck driver around ``planner`` for ``time_budget`` seconds.

    With ``refine`` every solution is refined (:mod:`needle_ompl.planners.refine`) inside
    the budget.

    The budget starts after the setup (problem, collision world, planner, compiled checks),
    whose duration is ``stats["setup_time"]``; ``stats["wall_time"]`` is the search's.
    With ``keep_tree`` an RG-RRT run also returns its search tree (node-to-parent chords).

    SIGINT (Ctrl-C) ends the search early and keeps the best plan found so far.
    """
    from .planners.bottleneck import BottleneckPlanner

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    seed_ompl(seed)
    t_setup = time.perf_counter()
    problem = NeedleProblem(scene, objective)
    factory = plugins.planner_factory(planner)
    inner = factory(problem.si, problem, seed=seed, **(planner_options or {}))
    driver = BottleneckPlanner(problem.si, problem, inner, epsilon, on_solution,
                               refine_plans=refine)
    problem.ss.setPlanner(driver)
    problem.ss.setup()  # the planners' setup loads every compiled check (NeedleProblem.warm)
    setup_time = time.perf_counter() - t_setup
    stop = {"interrupted": False}

    def handler(signum, frame):  # noqa: ARG001
        stop["interrupted"] = True

    previous = signal.signal(signal.SIGINT, handler) if _main_thread() else None
    t0 = time.perf_counter()  # the budget starts once everything is set up
    ptc = ob.PlannerTerminationCondition(
        lambda: stop["interrupted"] or time.perf_counter() - t0 >= time_budget)
    try:
        driver.solve(ptc)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    stats = {"setup_time": setup_time, "wall_time": time.perf_counter() - t0,
             "first_solution_time": driver.first_solution_time, "first_solution": driver.first_solution,
             "solutions": len(driver.trace),
             "refinements": len(driver.refinements),
             "refine_time": sum(r.time for r in driver.refinements)}
    stats.update(getattr(inner, "stats", {}))
    tree = getattr(inner, "tree", None)
    edges = None
    if keep_tree and tree is not None and tree.n > 1:
        child = np.flatnonzero(tree.parent[:tree.n] >= 0)
        edges = np.stack([tree.pos[tree.parent[child]], tree.pos[child]], axis=1)
    return PlanResult(scene, objective, planner, seed, time_budget, epsilon, driver.best_path,
                      list(driver.trace), stats, stop["interrupted"], edges, list(driver.solutions), refine)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def path_fields(s: Scene, p: NeedlePath | None, closest: bool = True) -> dict[str, Any]:
    """The plan-file fields that follow from the path (module docstring): ``start``,
    ``segments``, ``points``, the forces, ``length``, ``entry`` and (with ``closest``) the
    closest approaches; empty or null without a path."""
    if p is None:
        out: dict[str, Any] = {"segments": [], "points": [], "max_force": None, "insertion_force": None,
                               "shear_depth": None, "length": None, "entry": None}
        return out | ({"closest": []} if closest else {})
    body = p.to_dict()
    model = s.force_model
    out = {
        "start": body["start"],
        "segments": body["segments"],
        "points": p.sample(POINT_SPACING).points.tolist(),
        "max_force": force.bottleneck_cost(p.curvature, p.length, model, p.tissue),
        "insertion_force": force.insertion_force(p.curvature, p.length, model, p.tissue),
        "shear_depth": None if model.f_shear is None
        else force.shear_depth(p.curvature, p.length, model, model.f_shear, p.tissue),
        "length": p.total_length,
        "entry": region_of(s).entry(p.start_position, p.start_rotation[:, 2]),
    }
    if closest:
        out["closest"] = [a.to_dict() for a in closest_approaches(p, s.obstacles)]
    return out


def plan_to_dict(result: PlanResult, closest: bool = True) -> dict[str, Any]:
    """The plan-file form of a result (without ``closest``: no closest approaches, for callers
    that keep only the costs)."""
    s = result.scene
    out: dict[str, Any] = {"format": PLAN_FORMAT, "version": FORMAT_VERSION}
    out.update(path_fields(s, result.path, closest))
    out.update({
        "solved": result.solved,
        "objective": result.objective,
        "refine": result.refine,
        "planner": result.planner,
        "seed": result.seed,
        "time_budget": result.time_budget,
        "epsilon": result.epsilon,
        "interrupted": result.interrupted,
        "trace": [{"time": e.time, "max_force": e.max_force, "length": e.length,
                   "c_max": None if math.isinf(e.c_max) else e.c_max,
                   "refinement": None if e.sampled_cost is None else
                   {"before": e.sampled_cost, "after": e.objective_cost, "time": e.refine_time}}
                  for e in result.trace],
        "needle": {"kappa_max": s.needle.kappa_max, "diameter": s.needle.diameter,
                   "clearance": s.needle.clearance, "max_length": s.needle.max_length},
        "force_model": s.force_model.to_dict(),
        "scene": {"source": s.source, "name": s.name,
                  "insertion": s.insertion.tolist(), "target": s.target.tolist(),
                  "target_direction": None if s.target_direction is None else s.target_direction.tolist()},
        "stats": {k: (float(v) if isinstance(v, (float, np.floating)) else v)
                  for k, v in result.stats.items()},
    })
    if result.tree is not None:
        out["tree"] = np.round(result.tree, 3).tolist()
    return out
