"""`needle-ompl plan SCENE`: plan a force- or length-optimal insertion (Algorithm 1 on OMPL)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from .. import plugins
from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene YAML/JSON")
    parser.add_argument("--cost", choices=("force", "length", "risk"), default="force",
                        help="objective: bottleneck shaft force (default), insertion length, or risk "
                        "(the force plan of least executed CVaR under the noise options)")
    parser.add_argument("--planner", default="rgrrt",
                        help="inner planner: rgrrt (default), ompl-rrt, ompl-est, ompl-kpiece")
    parser.add_argument("--time", type=float, default=10.0, metavar="SECONDS", help="time budget")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--epsilon", type=float, default=1e-4, help="threshold factor: c_max = C/(1+eps)")
    parser.add_argument("--out", metavar="PLAN.json", help="write the plan here")
    parser.add_argument("--view", action="store_true", help="open the viewer on the result")
    parser.add_argument("--tree", action="store_true",
                        help="store RG-RRT's search tree in the plan (drawn by the viewer)")
    from .risk_cmd import add_noise_arguments

    add_noise_arguments(parser, "--risk-runs", None, "--risk-seed")


def run(args: argparse.Namespace) -> int:
    from .. import planning
    from .. import scene as scene_mod
    from ..closest import describe
    from ..path import write_json_atomic

    if not (math.isfinite(args.time) and args.time > 0):
        raise InputError("--time", "", f"must be a positive number of seconds, got {args.time}")
    if not (math.isfinite(args.epsilon) and args.epsilon > 0):
        raise InputError("--epsilon", "", f"must be positive, got {args.epsilon}")
    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    if args.planner not in plugins.names("planners"):
        raise InputError("--planner", "", f"unknown planner {args.planner!r} "
                         f"(known: {', '.join(plugins.names('planners'))})")
    from .risk_cmd import spec_from_args

    if args.risk_runs is not None and args.risk_runs < 1:
        raise InputError("--risk-runs", "", f"must be >= 1, got {args.risk_runs}")
    spec = spec_from_args(args, args.risk_runs if args.risk_runs is not None else 1)
    if args.risk_runs is None:
        spec = None
    t_load = time.perf_counter()
    scene = scene_mod.load(args.scene)
    load_time = time.perf_counter() - t_load
    out = Path(args.out) if args.out else None
    if out is not None and not out.parent.exists():
        raise InputError("--out", "", f"directory {out.parent} does not exist")
    live = sys.stderr.isatty()

    def show(entry) -> None:
        if live:
            print(f"\r  {entry.time:7.2f} s  best max force {entry.max_force:10.4g} mN/mm  "
                  f"length {entry.length:8.3f} mm", end="", file=sys.stderr, flush=True)

    if args.cost == "risk":
        from ..simulation.needle import Uncertainty
        from ..simulation.risk_plan import plan_for_risk

        noise = Uncertainty(args.kappa_sd, args.kappa_noise, args.phi_sd, args.sensor_sd)
        result = plan_for_risk(scene, args.planner, args.time, args.seed, args.epsilon, noise, args.alpha,
                               on_solution=show, keep_tree=args.tree)
    else:
        result = planning.plan(scene, args.cost, args.planner, args.time, args.seed, args.epsilon, show,
                               keep_tree=args.tree)
    if live and result.trace:
        print(file=sys.stderr)
    result.stats["load_time"] = load_time
    plan = planning.plan_to_dict(result)
    if spec is not None and result.solved:
        from ..simulation.risk import assess
        from .risk_cmd import describe, workers_of

        plan["risk"] = assess(args.scene, plan, spec, None, workers_of(args, spec.runs))
        print(f"risk: {describe(plan['risk'])}")
    if out is not None:
        write_json_atomic(out, plan)
    iters = result.stats.get("iterations")
    extra = f", {iters} iterations" if iters is not None else ""
    extra += f", scene {load_time:.2f} s, setup {result.stats['setup_time']:.2f} s"
    if result.solved:
        print(f"solved {scene.name}: max force {plan['max_force']:.4g} mN/mm, "
              f"length {plan['length']:.2f} mm, "
              f"{len(result.trace)} improvements, first after {result.stats['first_solution_time']:.3f} s"
              f"{extra} ({args.planner}, {args.cost}, seed {args.seed}, {args.time:g} s)"
              + (", interrupted" if result.interrupted else "")
              + (f"; closest: {describe(plan['closest'])}" if plan["closest"] else ""))
    else:
        print(f"no plan for {scene.name} within {args.time:g} s ({args.planner}, {args.cost}, "
              f"seed {args.seed}{extra})")
    if result.solved and args.view:
        from ..viz.live import view_plans

        view_plans([plan], scene)
    return 0 if result.solved else 3
