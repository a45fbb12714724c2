"""Options shared by ``steer`` and ``virtual-needle``: where the link is, the run's seed, and
(``steer``) the closed loop's settings, which are ``simulate``'s."""

from __future__ import annotations

import argparse
import math

from ..errors import InputError


def add_link_arguments(parser: argparse.ArgumentParser, peer: str) -> None:
    parser.add_argument("--listen", type=int, metavar="PORT",
                        help=f"wait for the {peer} to connect on PORT (0: any free port, printed)")
    parser.add_argument("--listen-host", default="127.0.0.1", metavar="HOST",
                        help="address to listen on (default 127.0.0.1: this machine only)")


def add_seed_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0,
                        help="seed: the run is run --run of 'simulate --seed K' (default 0)")
    parser.add_argument("--run", dest="run_index", type=int, default=0, metavar="R",
                        help="run index (default 0)")


def add_loop_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cost", choices=("force", "risk"), default="force",
                        help="objective of the replans (risk: corrected locally, as in simulate)")
    parser.add_argument("--correction", choices=("tree", "local"), default=None,
                        help="replan through the tree (default) or correct locally first (default with "
                        "--cost risk); only local correction replays exactly (tree replans are timed)")
    parser.add_argument("--replan-every", type=float, default=None, metavar="MM",
                        help="insertion between replans (default 2; 10 with local correction)")
    parser.add_argument("--replan-time", type=float, default=0.1, metavar="S",
                        help="longest tree replan (default 0.1)")
    parser.add_argument("--open-loop", action="store_true", help="execute the plan unchanged")


def loop_of(args: argparse.Namespace):
    """(Loop, correction name) of the loop options."""
    from ..simulation.controller import LOCAL_REPLAN_EVERY, Loop

    correction = args.correction or ("local" if args.cost == "risk" else "tree")
    every = args.replan_every if args.replan_every is not None else (
        LOCAL_REPLAN_EVERY if correction == "local" else 2.0)
    for flag, value in (("--replan-every", every), ("--replan-time", args.replan_time)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(flag, "", f"must be a positive number, got {value}")
    return Loop(every, args.replan_time, args.open_loop, correction == "local"), correction


def check_noise(args: argparse.Namespace) -> None:
    for name in ("kappa_sd", "kappa_noise", "phi_sd", "sensor_sd"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise InputError("--" + name.replace("_", "-"), "", f"must be a number >= 0, got {v}")


def address(text: str, flag: str) -> tuple[str, int]:
    from ..live.connection import parse_address

    try:
        return parse_address(text)
    except ValueError as e:
        raise InputError(flag, "", str(e)) from e


def plan_and_problem(plan_file: str, cost: str):
    """(plan dict, scene file, problem, path) of a solved plan file and its scene."""
    from ..path import from_dict, read_solved_plan
    from ..problem import NeedleProblem
    from .risk_cmd import plan_scene_file

    plan = read_solved_plan(plan_file)
    scene_file, scene = plan_scene_file(plan, plan_file)
    path = from_dict(plan, plan_file, scene.needle.kappa_max)
    return plan, scene_file, NeedleProblem(scene, "force" if cost == "risk" else cost), path
