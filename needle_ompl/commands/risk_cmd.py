"""`needle-ompl risk PLAN.json`: the distribution of a plan's executed peak f_perp under noise.

    risk PLAN.json [--kappa-sd S] [--kappa-noise S2] [--phi-sd A] [--sensor-sd E]
         [--loop closed|open] [--correction tree|local] [--runs K] [--alpha 0.9]
         [--params FILE] [--seed N] [--workers W] [--json]

``plan SCENE --risk-runs K`` takes the same options (``--risk-seed`` for ``--seed``) and writes
the block into the plan file as ``risk``.

The plan's own scene file (``scene.source``) must exist and be the scene the plan was made on.
See :mod:`needle_ompl.simulation.risk`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from ..errors import InputError
from .noise_options import add_uncertainty_arguments


def add_noise_arguments(parser: argparse.ArgumentParser, runs_flag: str = "--runs",
                        runs_default: int | None = 200, seed_flag: str = "--seed") -> None:
    """The noise and controller options of ``risk`` (also ``plan --risk-runs``)."""
    parser.add_argument(runs_flag, type=int, default=runs_default, metavar="K",
                        help=f"executions (default {runs_default})" if runs_default else
                        "estimate the plan's risk from K executions and write it into the plan")
    add_uncertainty_arguments(parser, 0.15, 0.1, 0.05, 0.3)
    parser.add_argument("--loop", choices=("closed", "open"), default="closed")
    parser.add_argument("--correction", choices=("tree", "local"), default="local",
                        help="closed loop's corrections (see simulate; default local)")
    parser.add_argument("--replan-every", type=float, default=None, metavar="MM",
                        help="closed loop: insertion between replans (default 10 with local "
                        "correction, 2 with the tree)")
    parser.add_argument("--replan-time", type=float, default=0.1, metavar="S",
                        help="closed loop: longest tree replan (default 0.1)")
    parser.add_argument("--alpha", type=float, default=0.9, help="CVaR level in (0, 1) (default 0.9)")
    parser.add_argument(seed_flag, dest="risk_seed", type=int, default=0,
                        help="seed of the executions (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: cores)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN.json")
    add_noise_arguments(parser)
    parser.add_argument("--params", metavar="FILE",
                        help="force model (e.g. a shear-probability fit) instead of the scene's")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def spec_from_args(args: argparse.Namespace, runs: int):
    from ..simulation.controller import LOCAL_REPLAN_EVERY, Loop
    from ..simulation.needle import Uncertainty
    from ..simulation.risk import RiskSpec

    local = args.correction == "local"
    every = args.replan_every if args.replan_every is not None else (LOCAL_REPLAN_EVERY if local else 2.0)
    for flag, value in (("--replan-every", every), ("--replan-time", args.replan_time)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(flag, "", f"must be a positive number, got {value}")
    spec = RiskSpec(Uncertainty(args.kappa_sd, args.kappa_noise, args.phi_sd, args.sensor_sd),
                    Loop(every, args.replan_time, args.loop == "open", local), runs, args.alpha,
                    args.risk_seed)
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
    lo, hi = block["cvar_ci"]
    dmg = "n/a" if block["p_damage"] is None else f"{100 * block['p_damage']:.1f} %"
    return (f"{block['runs']} {block['noise']['loop']}-loop executions: peak f_perp median "
            f"{block['peak_median']:.2f}, q90 {block['peak_q90']:.2f}, CVaR{round(100 * block['alpha'])} "
            f"{block['cvar']:.2f} [{lo:.2f}, {hi:.2f}] mN/mm; P(damage) {dmg}; P(contact) "
            f"{100 * block['p_contact']:.1f} %; target error median {block['target_error_median']:.3f} mm, "
            f"q90 {block['target_error_q90']:.3f}")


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
