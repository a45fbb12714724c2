"""Benchmark: how close 1-s plans come to the best known, with refinement and with every core.

    .venv/bin/python scripts/bench_convergence.py [--scenes 20] [--seeds 3] [--long 60]
                                                  [--speed-budget 10] [--repeats 1] [--workers 2]
                                                  [--out FILE]
                                                  [--refine-only | --speed-only [--speed-out FILE]]

On the study's sphere scenes (random_spheres_scene(i), i < --scenes), per scene and seed:

- ``baseline``: the planner as it was before refinement (``refine=False``, one tree: the
  same code path) for --long seconds, force objective; its trace gives its cost at 1 s and at
  --long s (the "baseline's best at 60 s");
- ``refined``: the refined planner, one tree, --long seconds (cost at 1 s and at --long s);
- ``length-baseline`` / ``length-refined``: the same for the length objective (the refined
  one for 1 s);
- ``speed``: the refined planner with --threads 1 and with --threads 2 for --speed-budget
  seconds, each alone on the machine: the time each first reaches 1.05 x the baseline's
  --long-s cost, and 1.05 x the refined planner's own --long-s cost (the first is met by the
  first refinement once refinement beats the baseline, so the second is the one that says
  what a second core buys); --repeats times each, --threads 1 and 2 in turn, the median time
  of the repeats taken.

Then the first solution from a fresh process (``needle-ompl plan --time 0.05``, five
processes) and the time of one refinement of each scene's sampled plan after 2,560
iterations (the fastest of three runs each; median over scenes); also each planner's cost at
1 s, 10 s and --long s over the scene's best known (the lowest cost of any force run of the
scene in this benchmark, every seed). Single-tree runs go two at a time (--workers) in a
spawn pool whose workers plan once first (numba's cache); the speed runs go one at a time.
Prints the ratios (medians and worst) and writes every record as JSON (--out, default
docs/convergence_bench.json). ``--refine-only``: only the time per refinement and the first
solutions, printed (a minute; run it from two checkouts in turn to compare them).
``--speed-only``: only the speed runs, their levels taken from the baseline and refined
records of an earlier full run (the --out file, read, not written; some 15 minutes); their
records go to --speed-out.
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
LEVEL = 1.05
REFINE_ITERATIONS = 2560


def _init() -> None:
    from needle_ompl.driver.planning import plan
    from needle_ompl.scenes.random_spheres import random_spheres_scene

    plan(random_spheres_scene(0), "force", "rgrrt", 0.2, 0)


def _cost_at(trace: list[tuple[float, float]], t: float) -> float:
    """The best cost reached by time t (inf before the first solution)."""
    return min((c for s, c in trace if s <= t), default=math.inf)


def _time_to(trace: list[tuple[float, float]], level: float) -> float:
    """When the trace first reaches ``level`` (inf: never)."""
    return next((s for s, c in trace if c <= level), math.inf)


def _run(job: tuple[str, int, int, float, int]) -> dict:
    from needle_ompl.driver.planning import plan
    from needle_ompl.scenes.random_spheres import random_spheres_scene

    kind, scene_seed, seed, budget, threads = job
    objective = "length" if kind.startswith("length") else "force"
    refine = not kind.endswith("baseline")
    r = plan(random_spheres_scene(scene_seed), objective, "rgrrt", budget, seed, refine=refine,
             threads=threads)
    trace = [(e.time, e.objective_cost) for e in r.trace]
    return {"kind": kind, "scene": scene_seed, "seed": seed, "budget": budget, "threads": threads,
            "trace": trace, "first_solution_time": r.stats["first_solution_time"],
            "refinements": r.stats.get("refinements"), "refine_time": r.stats.get("refine_time"),
            "iterations": r.stats.get("iterations")}


def _refine_times(scenes: int, repeats: int = 3) -> list[float]:
    """Seconds of one refinement of each scene's sampled plan after REFINE_ITERATIONS RG-RRT
    iterations (seed 0, unrefined: the same plans on any machine), the fastest of
    ``repeats`` runs each (after one warm-up)."""
    from needle_ompl.driver.planning import plan
    from needle_ompl.planners.refine import refine
    from needle_ompl.problem import NeedleProblem
    from needle_ompl.scenes.random_spheres import random_spheres_scene

    jobs = []
    for i in range(scenes):
        scene = random_spheres_scene(i)
        r = plan(scene, "force", "rgrrt", 10.0, 0, refine=False, iterations=REFINE_ITERATIONS)
        if r.path is not None:
            jobs.append((NeedleProblem(scene, "force"), r.path))
    refine(*jobs[0])
    out = []
    for problem, path in jobs:
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            refine(problem, path)
            best = min(best, time.perf_counter() - t0)
        out.append(best)
    return out


def _fresh_first_solutions(runs: int) -> list[float]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            plan_file = Path(tmp) / f"p{i}.json"
            subprocess.run([sys.executable, "-m", "needle_ompl.cli", "plan",
                            str(ROOT / "scenes" / "default.yaml"), "--time", "0.05", "--threads", "1",
                            "--seed", str(i), "--out", str(plan_file)], check=True, capture_output=True)
            out.append(json.loads(plan_file.read_text())["stats"]["first_solution_time"])
    return out


def _summary(values: list[float], worst=max) -> str:
    """Median and worst (``worst``: max for cost ratios, min for speed-ups) of the finite values."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    return f"median {statistics.median(finite):.4f}, worst {worst(finite):.4f} ({len(finite)}/{len(values)})"


def _speed_ups(pairs, speed: list[dict], best_base: dict, own_long: dict) -> tuple[list[float], list[float]]:
    """Per scene and seed, (time with --threads 1) / (time with --threads 2) to LEVEL x the
    baseline's and the refined planner's --long-s cost (each the median over the repeats),
    where both reach it."""
    traces: dict[tuple[int, int, int], list] = {}
    for r in speed:
        traces.setdefault((r["threads"], r["scene"], r["seed"]), []).append(r["trace"])
    speedups, speedups_own = [], []
    for i, s in pairs:
        if not math.isfinite(best_base[i, s]) or (1, i, s) not in traces or (2, i, s) not in traces:
            continue
        for level, out in ((LEVEL * best_base[i, s], speedups), (LEVEL * own_long[i, s], speedups_own)):
            a, b = (statistics.median(_time_to(tr, level) for tr in traces[t, i, s]) for t in (1, 2))
            if math.isfinite(a) and math.isfinite(b) and b > 0:
                out.append(a / b)
    return speedups, speedups_own


def _print_speed_ups(speedups: list[float], speedups_own: list[float], long: float) -> None:
    for name, vals in (("baseline", speedups), ("refined", speedups_own)):
        print(f"  speed-up --threads 2 vs 1, time to {LEVEL} x the {name} {long:g}-s cost: "
              f"{_summary(vals, min)}")


def _speed_only(args: argparse.Namespace) -> None:
    """The speed runs alone, at the levels of an earlier full run's records (args.out)."""
    records = json.loads(Path(args.out).read_text())["records"]
    by = {(r["kind"], r["scene"], r["seed"]): r for r in records}
    pairs = [(i, s) for i in range(args.scenes) for s in range(args.seeds)]
    best_base = {(i, s): _cost_at(by["baseline", i, s]["trace"], args.long) for i, s in pairs}
    own_long = {(i, s): _cost_at(by["refined", i, s]["trace"], args.long) for i, s in pairs}
    _init()
    speed = []
    for i, s in pairs:
        if math.isfinite(best_base[i, s]):
            for _ in range(args.repeats):
                for t in (1, 2):
                    speed.append(_run((f"speed-{t}", i, s, args.speed_budget, t)))
                    Path(args.speed_out).write_text(json.dumps({"args": vars(args), "records": speed},
                                                               indent=1))
    _print_speed_ups(*_speed_ups(pairs, speed, best_base, own_long), args.long)


def _print_call_times(refine_times: list[float], firsts: list[float]) -> None:
    print(f"  refinement per call: median {statistics.median(refine_times) * 1e3:.1f} ms "
          f"({len(refine_times)} calls, max {max(refine_times) * 1e3:.1f} ms)")
    print(f"  first solution, fresh process: median {statistics.median(firsts) * 1e3:.2f} ms, "
          f"max {max(firsts) * 1e3:.2f} ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--long", type=float, default=60.0)
    ap.add_argument("--speed-budget", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1,
                    help="speed runs per scene, seed and thread count, one after the other (each "
                         "time to a level the median of its repeats)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "docs" / "convergence_bench.json"))
    only = ap.add_mutually_exclusive_group()
    only.add_argument("--refine-only", action="store_true")
    only.add_argument("--speed-only", action="store_true")
    ap.add_argument("--speed-out", default=str(ROOT / "docs" / "convergence_speed.json"),
                    help="--speed-only: where its records go (rewritten after every run)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.refine_only:
        _print_call_times(_refine_times(args.scenes), _fresh_first_solutions(5))
        return 0
    if args.speed_only:
        _speed_only(args)
        return 0
    pairs = [(i, s) for i in range(args.scenes) for s in range(args.seeds)]
    single = [(k, i, s, args.long, 1) for i, s in pairs for k in ("baseline", "refined", "length-baseline")]
    single += [("length-refined", i, s, 1.0, 1) for i, s in pairs]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.workers, initializer=_init) as pool:
        records = pool.map(_run, single, chunksize=1)
    speed = [_run((f"speed-{t}", i, s, args.speed_budget, t))
             for i, s in pairs for _ in range(args.repeats) for t in (1, 2)]
    records += speed
    refine_times = _refine_times(args.scenes)
    firsts = _fresh_first_solutions(5)
    by = {(r["kind"], r["scene"], r["seed"]): r for r in records}
    best_base = {(i, s): _cost_at(by["baseline", i, s]["trace"], args.long) for i, s in pairs}
    best_length = {(i, s): _cost_at(by["length-baseline", i, s]["trace"], args.long) for i, s in pairs}
    own_long = {(i, s): _cost_at(by["refined", i, s]["trace"], args.long) for i, s in pairs}
    per_scene: dict[str, list[float]] = {"refined 1 s": [], f"refined {args.long:g} s": [],
                                         "baseline 1 s": [], "length refined 1 s": []}
    known = {}  # the "best known": the lowest force cost of any run of the scene
    for r in records:
        if not r["kind"].startswith("length"):
            key = r["scene"]
            known[key] = min(known.get(key, math.inf), _cost_at(r["trace"], math.inf))
    for kind in ("baseline", "refined"):
        for t in (1.0, 10.0, args.long):
            per_scene[f"{kind} {t:g} s / best known"] = [
                _cost_at(by[kind, i, s]["trace"], t) / known[i] for i, s in pairs
                if math.isfinite(known[i]) and known[i] > 0]
    for i, s in pairs:
        base = best_base[i, s]
        if not math.isfinite(base):
            continue
        per_scene["refined 1 s"].append(_cost_at(by["refined", i, s]["trace"], 1.0) / base)
        per_scene[f"refined {args.long:g} s"].append(own_long[i, s] / base)
        per_scene["baseline 1 s"].append(_cost_at(by["baseline", i, s]["trace"], 1.0) / base)
        if math.isfinite(best_length[i, s]):
            per_scene["length refined 1 s"].append(
                _cost_at(by["length-refined", i, s]["trace"], 1.0) / best_length[i, s])
    speedups, speedups_own = _speed_ups(pairs, speed, best_base, own_long)
    print(f"{args.scenes} scenes x {args.seeds} seeds, force objective unless said; cost / the baseline's "
          f"best at {args.long:g} s ({time.perf_counter() - t0:.0f} s):")
    for name, vals in per_scene.items():
        print(f"  {name:30s} {_summary(vals)}")
    _print_speed_ups(speedups, speedups_own, args.long)
    _print_call_times(refine_times, firsts)
    Path(args.out).write_text(json.dumps({"args": vars(args), "records": records,
                                          "refine_times": refine_times, "fresh_first_solutions": firsts},
                                         indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
