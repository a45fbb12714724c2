"""Options shared by ``steer`` and ``virtual-needle``: where the link is and the run's seed; the
noise and controller options are ``simulate``'s (:mod:`.noise_options`)."""

from __future__ import annotations

import argparse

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


def listening(args: argparse.Namespace, **options):
    """The link listening on ``--listen`` at ``--listen-host`` (``options``: the Link's), its
    address printed; InputError when the port cannot be had."""
    from ..live.connection import listen

    try:
        link = listen(args.listen, args.listen_host, **options)
    except OSError as e:
        raise InputError("--listen", "", f"cannot listen on {args.listen_host}:{args.listen} ({e})") from e
    print(f"listening on {link.host}:{link.port}", flush=True)
    return link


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
