"""`needle-ompl risk PLAN.json`: the distribution of a plan's executed peak f_perp under noise.

    risk PLAN.json [--kappa-sd S] [--kappa-noise S2] [--phi-sd A] [--sensor-sd E]
         [--loop closed|open] [--correction local|tree] [--replan-every MM] [--runs K]
         [--alpha 0.9] [--params FILE] [--seed N] [--workers W] [--json]

The noise and controller options and their defaults are ``simulate``'s
(:mod:`.noise_options`), so ``risk PLAN --seed N`` and ``simulate SCENE --plan PLAN --seed N``
with the same options execute the same runs. ``plan SCENE --risk-runs K`` takes the same
options (``--risk-seed`` for ``--seed``) and writes the block into the plan file as ``risk``.

The plan's own scene file (``scene.source``) must exist and be the scene the plan was made on.
See :mod:`needle_ompl.simulation.risk`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..errors import InputError
from .noise_options import add_execution_arguments, execution_from_args, loop_of, uncertainty_of
from .noise_options import describe as describe_execution


def add_risk_arguments(parser: argparse.ArgumentParser, runs_flag: str = "--runs",
                       runs_default: int | None = 200, seed_flag: str = "--seed") -> None:
    """The options of ``risk`` (also ``plan --risk-runs``): runs, the shared noise and controller
    options (:mod:`.noise_options`), the CVaR level, seed and workers."""
    parser.add_argument(runs_flag, type=int, default=runs_default, metavar="K",
                        help=f"executions (default {runs_default})" if runs_default else
                        "estimate the plan's risk from K executions and write it into the plan")
    add_execution_arguments(parser)
    parser.add_argument("--alpha", type=float, default=0.9, help="CVaR level in (0, 1) (default 0.9)")
    parser.add_argument(seed_flag, dest="risk_seed", type=int, default=0,
                        help="seed of the executions (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: cores)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN.json")
    add_risk_arguments(parser)
    parser.add_argument("--params", metavar="FILE",
                        help="force model (e.g. a shear-probability fit) instead of the scene's")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def spec_from_args(args: argparse.Namespace, runs: int):
    from ..simulation.risk import RiskSpec

    ex = execution_from_args(args)
    spec = RiskSpec(uncertainty_of(ex), loop_of(ex), runs, args.alpha, args.risk_seed)
    spec.check()
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", "", f"must be >= 1, got {args.workers}")
    return spec


def workers_of(args: argparse.Namespace, runs: int) -> int:
    import os

    return max(1, min(args.workers or os.cpu_count() or 1, runs))


def plan_scene_file(plan: dict[str, Any], plan_file: str):
    """The plan's scene file and its scene, checked to exist and to be the plan's scene."""
    from .. import scene as scene_mod
    from ..path import check_plan_scene

    info = plan.get("scene") or {}
    source = info.get("source")
    if not isinstance(source, str) or not source:
        raise InputError(plan_file, "scene.source", "the plan names no scene file")
    path = Path(source)
    if not path.is_absolute() and not path.is_file():
        path = Path(plan_file).parent / source
    if not path.is_file():
        raise InputError(plan_file, "scene.source", f"scene file {source} not found")
    scene = scene_mod.load(path)
    check_plan_scene(plan, plan_file, scene.insertion, scene.target, str(path))
    return str(path), scene


def describe(block: dict[str, Any]) -> str:
    """The summary line of a risk block: its statistics, the noise and controller that ran, and
    a flag when the plan's own bottleneck already passes the shear threshold median."""
    lo, hi = block["cvar_ci"]
    dmg = "n/a" if block["p_damage"] is None else f"{100 * block['p_damage']:.1f} %"
    flag = above_shear(block["nominal_peak"], block["f_shear"], block["nominal_p_damage"])
    return (f"{block['runs']} {block['noise']['loop']}-loop executions: peak f_perp median "
            f"{block['peak_median']:.2f}, q90 {block['peak_q90']:.2f}, CVaR{round(100 * block['alpha'])} "
            f"{block['cvar']:.2f} [{lo:.2f}, {hi:.2f}] mN/mm; P(damage) {dmg}; P(contact) "
            f"{100 * block['p_contact']:.1f} %; target error median {block['target_error_median']:.3f} mm, "
            f"q90 {block['target_error_q90']:.3f}; {describe_execution(block['noise'])}"
            + (f"; {flag}" if flag else ""))


def above_shear(nominal: float | None, f_shear: float | None, p_damage: float | None) -> str:
    """``plan above the shear threshold: nominal peak 19.6 > median 17.6 mN/mm, nominal P(damage)
    76 %`` when the plan's own bottleneck passes the shear threshold median, else '' (without
    ``p_damage``, from a record that predates it, the flag ends at the median)."""
    if nominal is None or f_shear is None or nominal <= f_shear:
        return ""
    return (f"plan above the shear threshold: nominal peak {nominal:.1f} > median {f_shear:.1f} mN/mm"
            + ("" if p_damage is None else f", nominal P(damage) {100 * p_damage:.0f} %"))


def run(args: argparse.Namespace) -> int:
    from ..path import from_dict, read_solved_plan
    from ..simulation.risk import assess

    spec = spec_from_args(args, args.runs)
    plan = read_solved_plan(args.plan)
    scene_file, scene = plan_scene_file(plan, args.plan)
    from_dict(plan, args.plan, scene.needle.kappa_max)
    if args.params is not None and not Path(args.params).is_file():
        raise InputError(args.params, "", "parameter file not found")
    block = assess(scene_file, plan, spec, args.params, workers_of(args, spec.runs))
    print(json.dumps(block) if args.json else describe(block))
    return 0
