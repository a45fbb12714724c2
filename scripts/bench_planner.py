"""Benchmark: RG-RRT against OMPL's oc.RRT and oc.KPIECE1 on seeded random sphere scenes.

    .venv/bin/python scripts/bench_planner.py [--scenes 20] [--time 10] [--long 60] [--workers 2]

Every planner runs as the force planner (Algorithm 1 around it) on the same scenes (the paper's
generator: radii 2-10 mm, at least four spheres, added while the trivial arc stays free,
kappa_max 0.02 /mm, needle 1 mm, clearance 1 mm), in a spawn pool whose workers first plan once
to load the numba cache. Per (scene, planner) run it records the time to the first solution
(success = a solution within ``--time``); the OMPL planners stop at their first solution, RG-RRT
runs ``--long`` seconds so that its cost at ``--time`` (read from the trace) and at ``--long``
come from one search. RG-RRT's iteration rate at a 5,000-node tree comes from one more run per
scene with restarts disabled (a restart empties the tree every 10,000 unsuccessful iterations,
so the normal runs seldom hold 5,000 nodes): iterations over wall time while the tree grows from
5,000 to 6,000 nodes, sampled at every termination check (every 256 iterations). Prints one
table and writes the raw records as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import statistics
import time
from pathlib import Path

PLANNERS = ("rgrrt", "ompl-rrt", "ompl-kpiece")
RATE = "rgrrt-rate"
"""Job kind: RG-RRT without restarts, run until its tree passes the window."""
WINDOW = (5000, 6000)


def _run(job: tuple[int, str, float, float]) -> dict:
    """One (scene, planner) run in a worker: the force planner with a sampling termination check."""
    from ompl import base as ob
    from ompl import util as ou

    from needle_ompl import plugins
    from needle_ompl.planners.bottleneck import BottleneckPlanner
    from needle_ompl.planning import seed_ompl
    from needle_ompl.problem import NeedleProblem
    from needle_ompl.scenes.random_spheres import random_spheres_scene

    seed, kind, budget, long_budget = job
    name = "rgrrt" if kind == RATE else kind
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    seed_ompl(seed)
    scene = random_spheres_scene(seed)
    problem = NeedleProblem(scene, "force")
    options = {"iteration_limit": 10**12} if kind == RATE else {}
    inner = plugins.planner_factory(name)(problem.si, problem, seed=seed, **options)
    driver = BottleneckPlanner(problem.si, problem, inner)
    problem.ss.setPlanner(driver)
    problem.ss.setup()
    limit = long_budget if kind == "rgrrt" else budget
    samples: list[tuple[float, int, int]] = []
    t0 = time.perf_counter()

    def stop() -> bool:
        now = time.perf_counter() - t0
        tree = getattr(inner, "tree", None)
        if tree is not None and WINDOW[0] <= tree.n <= WINDOW[1]:
            samples.append((now, inner.stats["iterations"], tree.n))
        if kind == RATE:
            return tree.n > WINDOW[1] or now >= long_budget
        if kind != "rgrrt" and driver.first_solution_time is not None:
            return True
        return now >= limit

    driver.solve(ob.PlannerTerminationCondition(stop))
    first = driver.first_solution_time
    trace = [(e.time, e.max_force) for e in driver.trace]
    at_budget = [c for t, c in trace if t <= budget]
    rate = None
    if len(samples) >= 2:
        # the first contiguous stretch of growth through the window (a restart resets the tree)
        run = [samples[0]]
        for s in samples[1:]:
            if s[2] < run[-1][2]:
                break
            run.append(s)
        if run[-1][0] > run[0][0] and run[-1][2] - run[0][2] >= 200:
            rate = (run[-1][1] - run[0][1]) / (run[-1][0] - run[0][0])
    return {"seed": seed, "planner": kind, "first_solution_time": first,
            "solved": first is not None and first <= budget,
            "cost_at_budget": at_budget[-1] if at_budget else None,
            "cost_at_long": trace[-1][1] if (trace and name == "rgrrt") else None,
            "iterations_per_s_at_5000": rate, "spheres": len(scene.obstacles)}


def _warm() -> None:
    """Load the numba cache and OMPL in this worker before anything is timed."""
    _run((10_000, "rgrrt", 0.3, 0.3))


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--long", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("out/bench_planner.json"))
    args = ap.parse_args()
    jobs = [(seed, kind, args.time, args.long) for seed in range(args.scenes) for kind in (*PLANNERS, RATE)]
    jobs.sort(key=lambda j: j[1] != "rgrrt")  # long runs first keeps the pool busy to the end
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.workers, initializer=_warm) as pool:
        records = pool.map(_run, jobs, chunksize=1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=1))

    print(f"{args.scenes} scenes, budget {args.time:g} s, {args.workers} workers")
    print(f"{'planner':12s} {'success':>8s} {'median first (s)':>17s} {'it/s @5000 nodes':>17s}")
    firsts: dict[str, float] = {}
    success: dict[str, int] = {}
    for name in PLANNERS:
        rows = [r for r in records if r["planner"] == name]
        times = [r["first_solution_time"] if r["solved"] else math.inf for r in rows]
        success[name] = sum(r["solved"] for r in rows)
        firsts[name] = _median(times)
        rates = [r["iterations_per_s_at_5000"] for r in records
                 if r["planner"] == RATE and r["iterations_per_s_at_5000"] and name == "rgrrt"]
        rate = f"{_median(rates):,.0f} (n={len(rates)})" if rates else "-"
        print(f"{name:12s} {success[name]:>5d}/{len(rows):<2d} {firsts[name]:>17.4f} {rate:>17s}")
    best_ompl = min(PLANNERS[1:], key=lambda n: (-success[n], firsts[n]))
    print(f"first-solution speed-up vs {best_ompl} (ratio of medians): "
          f"{firsts[best_ompl] / firsts['rgrrt']:.1f}x")
    pairs = [(r["cost_at_budget"], r["cost_at_long"]) for r in records
             if r["planner"] == "rgrrt" and r["cost_at_budget"] and r["cost_at_long"]]
    ratios = sorted(a / b for a, b in pairs)
    print(f"RG-RRT cost at {args.time:g} s / cost at {args.long:g} s: median {_median(ratios):.4f}, "
          f"max {max(ratios) if ratios else math.nan:.4f} over {len(ratios)} scenes")


if __name__ == "__main__":
    main()
