"""`needle-ompl bench SCENE...`: OMPL Benchmark runs, enriched logs and a Planner Arena database."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .. import plugins
from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenes", nargs="+", help="scene files")
    parser.add_argument("--planners", default="rgrrt,ompl-rrt,ompl-kpiece",
                        help="comma-separated planner names (default: rgrrt,ompl-rrt,ompl-kpiece)")
    parser.add_argument("--runs", type=int, default=10, help="runs per planner and scene")
    parser.add_argument("--time", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--cost", choices=("force", "length"), default="force")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, metavar="DIR")


def run(args: argparse.Namespace) -> int:
    from .. import scene as scene_mod
    from ..studies.benchmark import benchmark_scene, to_database

    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    known = plugins.names("planners")
    for p in planners:
        if p not in known:
            raise InputError("--planners", "", f"unknown planner {p!r} (known: {', '.join(known)})")
    if args.runs < 1:
        raise InputError("--runs", "", f"must be >= 1, got {args.runs}")
    if not (math.isfinite(args.time) and args.time > 0):
        raise InputError("--time", "", f"must be positive, got {args.time}")
    scenes = [scene_mod.load(s) for s in args.scenes]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    logs = []
    for i, scene in enumerate(scenes):
        log = out / f"{i:03d}-{scene.name}.log"
        res = benchmark_scene(scene, planners, args.runs, args.time, log, args.cost, args.seed + i)
        logs.append(log)
        print(f"{scene.name}: {res.runs} runs -> {log}")
    db = to_database(logs, out / "benchmark.db")
    print(f"database {db} (open with: DATABASE={db} plannerarena)")
    return 0
