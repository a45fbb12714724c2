"""Benchmark: RG-RRT against OMPL's oc.RRT and oc.KPIECE1 on seeded random sphere scenes.

    .venv/bin/python scripts/bench_planner.py [--scenes 20] [--time 10] [--long 60] [--workers 2]
    .venv/bin/python scripts/bench_planner.py --cold [--baseline REV] [--scenes 20] [--seeds 3]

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

``--cold`` measures what a user sees from a fresh process instead: ``needle-ompl plan SCENE
--time 1`` as a new process per (scene, seed), one at a time, for this checkout and, side by
side in the same run, for git revision ``--baseline`` (built into ``out/baseline-REV`` and run
through PYTHONPATH with the same interpreter and packages). Per run it reads the plan's
``first_solution_time`` (seconds of budget time to the first solution) and ``setup_time``,
and times the whole process; both code bases run once untimed first, so their numba caches
exist (a fresh clone compiles once, then loads the cache like here).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PLANNERS = ("rgrrt", "ompl-rrt", "ompl-kpiece")
RATE = "rgrrt-rate"
"""Job kind: RG-RRT without restarts, run until its tree passes the window."""
WINDOW = (5000, 6000)


def _run(job: tuple[int, str, float, float]) -> dict:
    """One (scene, planner) run in a worker: the force planner with a sampling termination check."""
    from ompl import base as ob
    from ompl import util as ou

    from needle_ompl import plugins
    from needle_ompl.driver.planning import seed_ompl
    from needle_ompl.planners.bottleneck import BottleneckPlanner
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


def baseline_site(rev: str) -> Path:
    """``needle_ompl`` of git revision ``rev``, installed (not editable) into out/baseline-REV/site."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    base = ROOT / "out" / f"baseline-{sha}"
    site = base / "site"
    if not (site / "needle_ompl").is_dir():
        src = base / "src"
        src.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(src)], input=archive.stdout, check=True)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                        str(src)], check=True)
    return site


def _cold_run(scene: Path, seed: int, env: dict[str, str]) -> dict:
    """One fresh ``needle-ompl plan SCENE --time 1`` process: its wall time and plan stats."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "plan.json"
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "needle_ompl.cli", "plan", str(scene), "--time", "1",
               "--seed", str(seed), "--out", str(out)]
        # cwd outside the checkout: from its root, `python -m` would import this checkout's package
        proc = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode not in (0, 3):
            raise RuntimeError(f"plan failed ({proc.returncode}): {proc.stderr.strip()}")
        stats = json.loads(out.read_text())["stats"]
    return {"wall": wall, "first": stats.get("first_solution_time"), "setup": stats.get("setup_time")}


def cold(args: argparse.Namespace) -> None:
    """Fresh-process first solutions and whole-process wall times, this code vs ``--baseline``."""
    from needle_ompl import scene as scene_mod
    from needle_ompl.scenes.random_spheres import random_spheres_scene

    codes = {"this": {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}}
    if args.baseline:
        site = baseline_site(args.baseline)
        codes[f"baseline {args.baseline}"] = {**codes["this"], "PYTHONPATH": str(site)}
    folder = Path(tempfile.mkdtemp(prefix="bench-cold-"))
    scenes = []
    for i in range(args.scenes):
        path = folder / f"spheres-{i}.yaml"
        scene_mod.save(path, random_spheres_scene(i))
        scenes.append(path)
    for env in codes.values():
        _cold_run(scenes[0], 0, env)  # numba caches exist before anything is timed
    records = []
    for path in scenes:
        for seed in range(args.seeds):
            for name, env in codes.items():
                records.append({"scene": path.stem, "seed": seed, "code": name, **_cold_run(path, seed, env)})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=1))
    keys = {(r["scene"], r["seed"]) for r in records}
    both = {k for k in keys if all(r["first"] is not None for r in records if (r["scene"], r["seed"]) == k)}
    print(f"fresh processes: {args.scenes} sphere scenes x {args.seeds} seeds, plan --time 1, one at a time")
    print(f"{'code':24s} {'solved':>7s} {'median first (ms)':>18s} {'max first (ms)':>15s} "
          f"{'median setup (s)':>17s} {'median wall (s)':>16s} {'max wall (s)':>13s}")
    medians = {}
    for name in codes:
        rows = [r for r in records if r["code"] == name]
        firsts = [r["first"] * 1e3 for r in rows if (r["scene"], r["seed"]) in both]
        medians[name] = _median(firsts)
        setups = [r["setup"] for r in rows if r["setup"] is not None]
        print(f"{name:24s} {sum(r['first'] is not None for r in rows):>3d}/{len(rows):<3d} "
              f"{medians[name]:>18.2f} {max(firsts, default=math.nan):>15.2f} "
              f"{_median(setups) if setups else math.nan:>17.3f} {_median([r['wall'] for r in rows]):>16.2f} "
              f"{max(r['wall'] for r in rows):>13.2f}")
    if len(codes) == 2:
        a, b = list(medians)
        print(f"median first solution (runs solved by both, n={len(both)}): {medians[b] / medians[a]:.0f}x "
              f"sooner than {b}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cold", action="store_true", help="fresh-process first solutions (see docstring)")
    ap.add_argument("--baseline", metavar="REV", help="with --cold: git revision to compare against")
    ap.add_argument("--seeds", type=int, default=3, help="with --cold: seeds per scene")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--long", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("out/bench_planner.json"))
    args = ap.parse_args()
    if args.cold:
        if args.out == Path("out/bench_planner.json"):
            args.out = Path("out/bench_planner_cold.json")
        cold(args)
        return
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
