"""Plan one scene: build the problem, run Algorithm 1 around a planner plugin, make the plan.

Plan file (``format: needle-ompl/plan``, version 1) = a path file (so ``needle-ompl force``
reads it) plus ``solved``, ``points`` (centreline base -> tip, <= 0.5 mm apart), ``max_force``
(bottleneck cost, mN/mm), ``nominal_p_damage`` (P(damage | max_force) under the force model's
shear threshold, :meth:`needle_ompl.params.ForceParams.p_damage`; null without ``f_shear`` or a
path; optional: older files lack it), ``insertion_force`` (mN), ``shear_depth`` (mm or null),
``length`` (mm), ``entry`` (where the needle enters: ``point``, ``normal`` the inward skin normal or the
patch's / cone's axis, null without one, ``angle`` between the needle and it, rad),
``objective``, ``refine`` (whether every solution was refined), ``planner``, ``seed``,
``time_budget``, ``epsilon``, ``cost`` (the objective's cost of the plan, in its unit; null
without one), ``trace`` (one entry per improved solution: ``time``, ``max_force``,
``length``, ``cost`` (the objective's), ``c_max`` (null: none yet, or a polisher's round),
``refinement``: the objective's cost ``before`` and ``after`` refinement and its ``time``,
null when not refined; ``source``: ``search``, ``polish`` (a round between slices) or
``polisher`` (:mod:`needle_ompl.driver.polisher`)), ``needle``, ``force_model``,
``scene``, ``stats`` (with several processes each one's under ``trees``) and ``closest``
(the closest approach of the centreline to every obstacle, nearest first: ``obstacle``,
``distance`` mm, ``depth`` mm from the insertion point, ``point``; :mod:`needle_ompl.world.closest`);
optionally ``tree`` (RG-RRT's search tree, tree 0's with several, as [[x0, y0, z0], [x1, y1,
z1]] node-to-parent chords, mm).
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

from .. import force, plugins
from ..path import FORMAT_VERSION, PLAN_FORMAT, NeedlePath
from ..problem import OBJECTIVES, NeedleProblem
from ..regions.insertion import region_of
from ..scene import Scene
from ..world.closest import closest_approaches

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
         refine: bool = True, threads: int = 1, iterations: int | None = None) -> PlanResult:
    """Run the bottleneck driver around ``planner`` for ``time_budget`` seconds.

    With ``refine`` every solution is refined (:mod:`needle_ompl.planners.refine`) inside
    the budget; refinement knows the built-in objectives only, so a cost plugin
    (:mod:`needle_ompl.objective`) plans without it (``refine`` False in the result) and
    with the rgrrt planner only. ``threads`` > 1 runs that many processes sharing c_max
    (:mod:`needle_ompl.driver.tree_pool`): RG-RRT trees (tree 0 has ``seed``, tree k a seed derived
    from it), and with ``refine`` the last of them a polisher instead
    (:mod:`needle_ompl.driver.polisher`) while the trees search without polishing.
    ``iterations``: the budget is that many RG-RRT iterations per tree instead of seconds
    (rounded up to whole slices of :data:`SLICE_ITERATIONS` with more than one tree), so the
    same seed and thread count give the same plan.

    The budget starts after the setup (problem, collision world, planner, compiled checks),
    whose duration is ``stats["setup_time"]``; ``stats["wall_time"]`` is the search's.
    With ``keep_tree`` an RG-RRT run also returns its search tree (node-to-parent chords).

    SIGINT (Ctrl-C) ends the search early and keeps the best plan found so far.
    """
    from ..planners.bottleneck import SLICE_ITERATIONS, BottleneckPlanner
    from ..planners.refine import warm as warm_refinement
    from .polisher import run_polisher
    from .tree_pool import TreePool, merged

    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if (threads > 1 or iterations is not None) and planner != "rgrrt":
        raise ValueError("threads and iterations need the rgrrt planner")
    if objective not in OBJECTIVES:
        if planner != "rgrrt":
            raise ValueError(f"the cost plugin {objective!r} needs the rgrrt planner (OMPL's own "
                             f"planners propagate the built-in costs {', '.join(OBJECTIVES)} only)")
        refine = False
    if iterations is not None and threads > 1:
        iterations = -(-int(iterations) // SLICE_ITERATIONS) * SLICE_ITERATIONS
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    seed_ompl(seed)
    t_setup = time.perf_counter()
    problem = NeedleProblem(scene, objective)
    factory = plugins.planner_factory(planner)

    def tree(tree_seed: int, show) -> tuple[ob.Planner, BottleneckPlanner]:
        inner = factory(problem.si, problem, seed=tree_seed, **(planner_options or {}))
        driver = BottleneckPlanner(problem.si, problem, inner, epsilon, show, refine_plans=refine)
        problem.ss.setPlanner(driver)
        problem.ss.setup()  # the planners' setup loads every compiled check (NeedleProblem.warm)
        return inner, driver

    inner, driver = tree(seed, on_solution)
    stop = {"interrupted": False}

    def handler(signum, frame):  # noqa: ARG001
        stop["interrupted"] = True

    def budget(inner_planner, also=lambda: False) -> ob.PlannerTerminationCondition:
        if iterations is not None:
            return ob.PlannerTerminationCondition(
                lambda: stop["interrupted"] or also() or inner_planner.stats["iterations"] >= iterations)
        return ob.PlannerTerminationCondition(
            lambda: stop["interrupted"] or also() or time.perf_counter() - t0 >= time_budget)

    polisher = threads > 1 and refine

    def beside_polisher(d: BottleneckPlanner, shared) -> None:
        """A search tree of a pool with a polisher: no polishing of its own, and (a budget in
        seconds) every plan it accepts handed to the polisher's slot at once."""
        d.polish = False
        if iterations is None:
            d.on_plan = shared.slot.put

    def run_child(k: int, link) -> None:
        nonlocal t0
        if polisher and k == threads - 1:
            warm_refinement(problem)  # its pages copied on write now, not in its first rounds
            t0 = link.start()
            run_polisher(problem, link, t0, None if iterations is not None else t0 + time_budget,
                         lambda: stop["interrupted"])
            return
        child_inner, child = tree(tree_seed(seed, k), None)
        t0 = link.start()  # tree 0's start of the budget
        child.on_slice, child.clock = link.barrier, t0
        if polisher:
            beside_polisher(child, link.shared)
        child.solve(budget(child_inner, lambda: link.stop))
        link.done(*child.unreported(), _tree_stats(child_inner, child))

    previous = signal.signal(signal.SIGINT, handler) if _main_thread() else None
    t0 = math.nan
    pool = (TreePool.fork(threads - 1, run_child, iterations is not None, polisher)
            if threads > 1 else None)  # setup
    setup_time = time.perf_counter() - t_setup
    t0 = time.perf_counter()  # the budget starts once everything is set up
    driver.clock = t0
    if pool is not None:
        pool.start(t0)
        driver.on_slice = _barrier(pool, driver, on_solution)
        if polisher:
            beside_polisher(driver, pool.shared)
    try:
        driver.solve(budget(inner))
        if pool is not None:
            pool.finish(*driver.unreported())
    except BaseException:
        if pool is not None:
            pool.kill()
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    wall = time.perf_counter() - t0
    own = _tree_stats(inner, driver)
    if pool is None:
        trace, solutions, best = list(driver.trace), list(driver.solutions), driver.best_path
        stats = own
    else:
        kept = merged(pool.improvements)
        trace, solutions = [i.entry for i in kept], [i.path for i in kept]
        best = solutions[-1] if solutions else None
        stats = _pooled([own] + [pool.summaries[k] for k in sorted(pool.summaries)])
    stats = {"setup_time": setup_time, "wall_time": wall, **stats, "solutions": len(trace),
             "threads": threads}
    if iterations is not None:
        stats["iteration_budget"] = iterations
    tree_arrays = getattr(inner, "tree", None)
    edges = None
    if keep_tree and tree_arrays is not None and tree_arrays.n > 1:
        child = np.flatnonzero(tree_arrays.parent[:tree_arrays.n] >= 0)
        edges = np.stack([tree_arrays.pos[tree_arrays.parent[child]], tree_arrays.pos[child]], axis=1)
    return PlanResult(scene, objective, planner, seed, time_budget, epsilon, best, trace, stats,
                      stop["interrupted"], edges, solutions, refine)


def tree_seed(seed: int, k: int) -> int:
    """The seed of search tree k (tree 0: ``seed`` itself)."""
    if k == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0] & 0x7FFFFFFF)


def _tree_stats(inner, driver) -> dict[str, Any]:
    """One tree's statistics: its first solution, refinements and the inner planner's counts."""
    out = {"role": "search", "first_solution_time": driver.first_solution_time,
           "first_solution": driver.first_solution,
           "refinements": len(driver.refinements), "polishings": driver.polishings,
           "refine_time": sum(r.time for r in driver.refinements),
           "shared_updates": driver.shared_updates, "best_cost": driver.trace[-1].objective_cost
           if driver.trace else None, "threshold": driver.problem.threshold.value,
           "shared_cost": None if math.isinf(driver.shared_cost) else driver.shared_cost}
    out.update(getattr(inner, "stats", {}))
    return out


def _pooled(trees: list[dict[str, Any]]) -> dict[str, Any]:
    """Several trees' statistics as one: the earliest first solution, summed counts, and
    each tree's own under ``trees``."""
    firsts = [t for t in trees if t["first_solution_time"] is not None]
    first = min(firsts, key=lambda t: t["first_solution_time"]) if firsts else trees[0]
    out: dict[str, Any] = {"first_solution_time": first["first_solution_time"],
                           "first_solution": first["first_solution"]}
    for key in ("refinements", "polishings", "refine_time", "iterations", "restarts", "nodes", "solve_time"):
        if any(key in t for t in trees):
            out[key] = sum(t.get(key, 0) for t in trees)
    out["trees"] = trees
    return out


def _barrier(pool, driver, on_solution):
    """Tree 0's end of a slice: the pool's barrier; another tree's plan cheaper than all so far
    is reported to ``on_solution`` and handed to tree 0's polishing."""
    shown = {"cost": math.inf}

    def barrier(entries, paths):
        before = len(pool.improvements)
        best = pool.barrier(entries, paths)
        for i in pool.improvements[before:]:
            if i.tree > 0 and i.entry.objective_cost < shown["cost"]:
                driver.adopt(i.path, i.entry.objective_cost)
                if on_solution is not None:
                    on_solution(i.entry)
        shown["cost"] = min(shown["cost"], best)
        return best

    return barrier


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def path_fields(s: Scene, p: NeedlePath | None, closest: bool = True) -> dict[str, Any]:
    """The plan-file fields that follow from the path (module docstring): ``start``,
    ``segments``, ``points``, the forces, ``length``, ``entry`` and (with ``closest``) the
    closest approaches; empty or null without a path."""
    if p is None:
        out: dict[str, Any] = {"segments": [], "points": [], "max_force": None, "nominal_p_damage": None,
                               "insertion_force": None, "shear_depth": None, "length": None, "entry": None}
        return out | ({"closest": []} if closest else {})
    body = p.to_dict()
    model = s.force_model
    peak = force.bottleneck_cost(p.curvature, p.length, model, p.tissue)
    out = {
        "start": body["start"],
        "segments": body["segments"],
        "points": p.sample(POINT_SPACING).points.tolist(),
        "max_force": peak,
        "nominal_p_damage": model.p_damage(peak),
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
        "cost": result.trace[-1].objective_cost if result.solved and result.trace else None,
        "trace": [{"time": e.time, "max_force": e.max_force, "length": e.length, "cost": e.objective_cost,
                   "c_max": None if math.isinf(e.c_max) else e.c_max,
                   "refinement": None if e.sampled_cost is None else
                   {"before": e.sampled_cost, "after": e.objective_cost, "time": e.refine_time},
                   "source": e.source}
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
