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
    parser.add_argument("--cost", default="force", metavar="NAME",
                        help="objective: force, the bottleneck shaft force (default), length, the insertion "
                        "length, risk (the force plan of least executed CVaR under the noise options, when "
                        "its lead over the best nominal plan is sure), or "
                        "an installed cost plugin (planned by rgrrt, not refined; docs/plugins.md)")
    parser.add_argument("--planner", default="rgrrt",
                        help="inner planner: rgrrt (default), ompl-rrt, ompl-est, ompl-kpiece")
    parser.add_argument("--time", type=float, default=10.0, metavar="SECONDS", help="time budget")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="processes sharing c_max: search trees, and with refinement one of them "
                        "a polisher refining the best plan on its own core (default: every core with "
                        "rgrrt, 1 with OMPL's planners; 1 for the paper's single-thread figures)")
    parser.add_argument("--iterations", type=int, default=None, metavar="N",
                        help="budget in RG-RRT iterations per tree instead of --time seconds: the same "
                        "seed and --threads then give the same plan")
    parser.add_argument("--no-refine", dest="refine", action="store_false",
                        help="report the search's plans as found (the paper's planner), without "
                        "locally refining each (see `needle-ompl refine`)")
    parser.add_argument("--epsilon", type=float, default=1e-4, help="threshold factor: c_max = C/(1+eps)")
    parser.add_argument("--out", metavar="PLAN.json", help="write the plan here")
    parser.add_argument("--view", action="store_true", help="open the viewer on the result")
    parser.add_argument("--alternatives", type=int, default=1, metavar="K",
                        help="skin-entry scenes: the K best plans whose entry points lie at least "
                        "--alternatives-spacing apart, each planned for --time s, written to OUT, "
                        "OUT.2.json, ... best first")
    parser.add_argument("--alternatives-spacing", type=float, default=None, metavar="MM",
                        help="least distance between the alternatives' entry points (default 20 mm)")
    parser.add_argument("--tree", action="store_true",
                        help="store RG-RRT's search tree in the plan (drawn by the viewer)")
    from .risk_cmd import add_risk_arguments

    add_risk_arguments(parser, "--risk-runs", None, "--risk-seed")


def run(args: argparse.Namespace) -> int:
    from .. import scene as scene_mod
    from ..driver import planning
    from ..path import write_json_atomic
    from ..validate import created_folder, output_folder

    if not (math.isfinite(args.time) and args.time > 0):
        raise InputError("--time", "", f"must be a positive number of seconds, got {args.time}")
    if not (math.isfinite(args.epsilon) and args.epsilon > 0):
        raise InputError("--epsilon", "", f"must be positive, got {args.epsilon}")
    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    threads = _threads(args)
    if args.iterations is not None and args.iterations < 1:
        raise InputError("--iterations", "", f"must be >= 1, got {args.iterations}")
    if args.iterations is not None and args.planner != "rgrrt":
        raise InputError("--iterations", "", f"counts RG-RRT's iterations; not available with {args.planner}")
    if args.planner not in plugins.names("planners"):
        raise InputError("--planner", "", f"unknown planner {args.planner!r} "
                         f"(known: {', '.join(plugins.names('planners'))})")
    _check_cost(args)
    from .risk_cmd import spec_from_args

    if args.risk_runs is not None and args.risk_runs < 1:
        raise InputError("--risk-runs", "", f"must be >= 1, got {args.risk_runs}")
    execution = spec_from_args(args, args.risk_runs if args.risk_runs is not None else 1)
    spec = None if args.risk_runs is None else execution
    if args.alternatives < 1:
        raise InputError("--alternatives", "", f"must be >= 1, got {args.alternatives}")
    from ..driver.alternatives import DEFAULT_SPACING

    spacing = DEFAULT_SPACING if args.alternatives_spacing is None else args.alternatives_spacing
    if not (math.isfinite(spacing) and spacing > 0):
        raise InputError("--alternatives-spacing", "", f"must be a positive number of mm, got {spacing}")
    t_load = time.perf_counter()
    scene = scene_mod.load(args.scene)
    if args.alternatives > 1 and scene.skin is None:
        raise InputError("--alternatives", "", f"needs a scene that enters through the skin; {args.scene} "
                         "has a fixed insertion site (scene from-segmentation --entry skin)")
    load_time = time.perf_counter() - t_load
    out = Path(args.out) if args.out else None
    if out is not None:
        output_folder(out.parent, "--out")
    live = sys.stderr.isatty()

    def show(entry) -> None:
        if live:
            print(f"\r  {entry.time:7.2f} s  best max force {entry.max_force:10.4g} mN/mm  "
                  f"length {entry.length:8.3f} mm", end="", file=sys.stderr, flush=True)

    def plan_once(current) -> planning.PlanResult:
        if args.cost == "risk":
            from ..simulation.risk_plan import plan_for_risk

            return plan_for_risk(current, args.planner, args.time, args.seed, args.epsilon, execution.u,
                                 args.alpha, on_solution=show, keep_tree=args.tree, refine=args.refine,
                                 threads=threads, iterations=args.iterations)
        return planning.plan(current, args.cost, args.planner, args.time, args.seed, args.epsilon, show,
                             keep_tree=args.tree, refine=args.refine, threads=threads,
                             iterations=args.iterations)

    if args.alternatives > 1:
        from ..driver.alternatives import alternatives

        results = alternatives(scene, args.alternatives, spacing, plan_once) or [plan_once(scene)]
    else:
        results = [plan_once(scene)]
    if live and any(r.trace for r in results):
        print(file=sys.stderr)
    plans = []
    for rank, result in enumerate(results, 1):
        result.stats["load_time"] = load_time
        plan = planning.plan_to_dict(result)
        if spec is not None and result.solved:
            from ..simulation.risk import assess
            from .risk_cmd import describe, workers_of

            plan["risk"] = assess(args.scene, plan, spec, None, workers_of(args, spec.runs))
            print(f"risk: {describe(plan['risk'])}")
        plans.append(plan)
        _report(scene, result, plan, args, load_time, rank if len(results) > 1 else None)
        _warn_above_shear(scene, plan, rank if len(results) > 1 else None)
    if out is not None:
        from ..driver.alternatives import numbered

        with created_folder(out.parent, "--out"):
            for rank, plan in enumerate(plans, 1):
                write_json_atomic(numbered(out, rank), plan)
    solved = [p for p in plans if p["solved"]]
    if solved and args.view:
        from ..viz.live import view_plans

        view_plans(solved, scene)
    return 0 if solved else 3


def _warn_above_shear(scene, plan, rank: int | None) -> None:
    """One line on stderr when the plan's own bottleneck passes the shear threshold median."""
    from .risk_cmd import above_shear

    if not plan["solved"]:
        return
    flag = above_shear(plan["max_force"], scene.force_model.f_shear, plan.get("nominal_p_damage"))
    if flag:
        which = "" if rank is None else f" (alternative {rank})"
        print(f"warning{which}: {flag}", file=sys.stderr)


def _check_cost(args: argparse.Namespace) -> None:
    """--cost names risk or a registered cost; a cost plugin needs the rgrrt planner."""
    from ..problem import OBJECTIVES

    costs = plugins.names("costs")
    if args.cost != "risk" and args.cost not in costs:
        raise InputError("--cost", "", f"unknown cost {args.cost!r} (known: {', '.join(costs)}, risk)")
    if args.cost not in (*OBJECTIVES, "risk") and args.planner != "rgrrt":
        raise InputError("--planner", "", f"the cost plugin {args.cost!r} is planned by rgrrt only "
                         f"(OMPL's planners propagate {', '.join(OBJECTIVES)}), not {args.planner}")


def _threads(args: argparse.Namespace) -> int:
    """--threads, checked; by default every core with RG-RRT and one with OMPL's planners (their
    random numbers come from one process-wide generator, so forked copies would search alike)."""
    import os

    if args.threads is None:
        return (os.cpu_count() or 1) if args.planner == "rgrrt" else 1
    if args.threads < 1:
        raise InputError("--threads", "", f"must be >= 1, got {args.threads}")
    if args.threads > 1 and args.planner != "rgrrt":
        raise InputError("--threads", "", f"parallel trees need the rgrrt planner, not {args.planner}")
    return args.threads


def _report(scene, result, plan, args: argparse.Namespace, load_time: float, rank: int | None) -> None:
    """The summary line of one plan (``rank`` among alternatives)."""
    from ..world.closest import describe

    iters = result.stats.get("iterations")
    extra = f", {iters} iterations" if iters is not None else ""
    if result.stats.get("threads", 1) > 1:
        roles = [t.get("role") for t in result.stats.get("trees", [])]
        trees = roles.count("search")
        extra += f" in {trees} tree{'s' if trees > 1 else ''}"
        extra += " and a polisher" if "polisher" in roles else ""
    extra += f", scene {load_time:.2f} s, setup {result.stats['setup_time']:.2f} s"
    head = scene.name if rank is None else f"{scene.name} (alternative {rank})"
    if result.solved:
        entry = plan.get("entry") or {}
        where = ""
        if scene.skin is not None and entry.get("point") is not None:
            x, y, z = entry["point"]
            where = f", entry ({x:.1f}, {y:.1f}, {z:.1f}) at {entry['angle']:.3f} rad to the normal"
        # the plan descends from the search's last solution, refined and then polished
        origin = next((e for e in reversed(result.trace) if e.source == "search"), None)
        if origin is not None and origin.sampled_cost is not None:
            unit = "mm" if result.objective == "length" else "mN/mm"
            where += (f", refined {origin.sampled_cost:.4g} -> {result.trace[-1].objective_cost:.4g} {unit}"
                      f" ({result.stats['refinements']} refinements, {result.stats['refine_time']:.3f} s)")
        if args.cost not in ("force", "length", "risk"):  # a cost plugin: its own cost first
            where = f", {result.objective} cost {plan['cost']:.6g}{where}"
        print(f"solved {head}: max force {plan['max_force']:.4g} mN/mm, "
              f"length {plan['length']:.2f} mm{where}, "
              f"{len(result.trace)} improvements, first after {result.stats['first_solution_time']:.3f} s"
              f"{extra} ({args.planner}, {args.cost}, seed {args.seed}, {_budget(args)})"
              + (", interrupted" if result.interrupted else "")
              + (f"; closest: {describe(plan['closest'])}" if plan["closest"] else ""))
    else:
        print(f"no plan for {head} within {_budget(args)} ({args.planner}, {args.cost}, "
              f"seed {args.seed}{extra})")


def _budget(args: argparse.Namespace) -> str:
    return f"{args.iterations} iterations" if args.iterations is not None else f"{args.time:g} s"
