"""`needle-ompl refine PLAN.json`: locally optimise a plan's arcs for its scene and objective."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN.json", help="plan file (its scene.source is the scene)")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--time", type=float, default=1.0, metavar="SECONDS",
                        help="longest refinement (default 1 s; it stops earlier once rounds stop gaining)")
    budget.add_argument("--converge", action="store_true",
                        help="refine until rounds stop gaining, however long (a result of the plan alone)")
    parser.add_argument("--remeshes", type=int, default=None, metavar="N",
                        help="passes from the converged plan with its segments moved, in a row without "
                             "a gain, before it ends (default 3; 0: none, faster, may stop in a local "
                             "minimum of where the segments fall)")
    parser.add_argument("--cost", choices=("force", "length"), default=None,
                        help="objective (default: the plan's; a risk plan refines for force)")
    parser.add_argument("--out", metavar="OUT.json", help="write the refined plan here (default: print only)")


def run(args: argparse.Namespace) -> int:
    from ..driver.planning import path_fields
    from ..path import from_dict, read_solved_plan, write_json_atomic
    from ..planners.refine import plan_fault, warm
    from ..planners.refine_rounds import REMESHES, refine_for
    from ..problem import NeedleProblem
    from ..validate import created_folder, output_folder
    from .risk_cmd import plan_scene_file

    if not (math.isfinite(args.time) and args.time > 0):
        raise InputError("--time", "", f"must be a positive number of seconds, got {args.time}")
    remeshes = REMESHES if args.remeshes is None else args.remeshes
    if remeshes < 0:
        raise InputError("--remeshes", "", f"must be 0 or more, got {remeshes}")
    plan = read_solved_plan(args.plan)
    objective = args.cost or {"risk": "force"}.get(plan.get("objective"), plan.get("objective"))
    if objective not in ("force", "length"):
        raise InputError(args.plan, "objective", f"force or length, got {plan.get('objective')!r}")
    out = Path(args.out) if args.out else None
    if out is not None:
        output_folder(out.parent, "--out")
    _, scene = plan_scene_file(plan, args.plan)
    path = from_dict(plan, args.plan, scene.needle.kappa_max)
    problem = NeedleProblem(scene, objective)
    if problem.tissue is not None:
        path = problem.tissue.split(path)
    problem.warm()  # the compiled checks and refinement's kernels loaded (or compiled, on a
    warm(problem)  # cold cache) before --time starts
    result = refine_for(problem, path, None if args.converge else args.time, remeshes=remeshes)
    fault = plan_fault(problem, result.path)
    if fault is not None:
        raise InputError(args.plan, "segments", f"no valid plan near this one: {fault}")
    unit = "mm" if objective == "length" else "mN/mm"
    change = 0.0 if result.before == 0 else 100.0 * (result.after - result.before) / result.before
    print(f"refined {args.plan} ({objective}): {result.before:.6g} -> {result.after:.6g} {unit} "
          f"({change:+.2f} %), {result.path.n_segments} segments, {result.time:.3f} s"
          + (f"; wrote {out}" if out is not None else ""))
    if out is not None:
        refined = dict(plan)
        refined.update(path_fields(scene, result.path))
        refined["refinement"] = {"objective": objective, **result.to_dict()}
        with created_folder(out.parent, "--out"):
            write_json_atomic(out, refined)
    return 0
