"""`needle-ompl virtual-needle PLAN.json`: the simulated needle and tracker behind OpenIGTLink,
for ``steer`` without hardware.

    virtual-needle PLAN.json (--listen PORT | --connect HOST:PORT) [noise options]
                   [--seed K --run R] [--rate HZ] [--speed MM_S] [--lockstep]
                   [--drop-after MM --drop-for S] [--nan-rate P] [--jump-at MM --jump MM]
                   [--disconnect-at MM] [--latency MS] [--out RUN_DIR]

The needle starts at the plan's insertion pose (where the robot holds it). With the
seed and noise of ``simulate --seed K`` it is that simulation's run ``--run``; ``--lockstep``
reads the tip where the simulator does, so ``steer`` against it gives ``simulate``'s run
exactly. ``--out``: the true executed run in the simulation results format. Ends when the
steering session reports done or aborted (exit 0), or on Ctrl-C (130). See
:mod:`needle_ompl.live.virtual_needle`.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from ..errors import InputError
from .live_options import add_link_arguments, add_seed_arguments
from .noise_options import add_noise_arguments, uncertainty_of


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="PLAN.json", help="the plan whose insertion pose the needle "
                        "starts at (its scene file must exist)")
    add_link_arguments(parser, "controller")
    parser.add_argument("--connect", metavar="HOST:PORT", help="connect to a steer --listen here")
    add_noise_arguments(parser)
    add_seed_arguments(parser)
    parser.add_argument("--rate", type=float, default=40.0, metavar="HZ", help="tracker rate (default 40)")
    parser.add_argument("--speed", type=float, default=5.0, metavar="MM_S",
                        help="insertion speed (default 5)")
    parser.add_argument("--lockstep", action="store_true",
                        help="one reading after each executed step, no motion time (equals simulate)")
    parser.add_argument("--tip-device", default="NeedleTipToReference", metavar="NAME")
    faults = parser.add_argument_group("faults")
    faults.add_argument("--drop-after", type=float, metavar="MM", help="stop the readings at this depth ...")
    faults.add_argument("--drop-for", type=float, default=0.5, metavar="S",
                        help="... for this long (default 0.5)")
    faults.add_argument("--nan-rate", type=float, default=0.0, metavar="P", help="share of NaN readings")
    faults.add_argument("--jump-at", type=float, metavar="MM", help="one reading off by --jump at this depth")
    faults.add_argument("--jump", type=float, default=20.0, metavar="MM",
                        help="size of that jump (default 20)")
    faults.add_argument("--disconnect-at", type=float, metavar="MM", help="drop the connection once here")
    faults.add_argument("--latency", type=float, default=0.0, metavar="MS", help="delay of every message out")
    parser.add_argument("--out", metavar="RUN_DIR", help="write the true executed run here")


def _check(args: argparse.Namespace) -> None:
    from .noise_options import check_noise

    check_noise(vars(args))
    if (args.listen is None) == (args.connect is None):
        raise InputError("--listen", "", "give --listen PORT or --connect HOST:PORT (one of them)")
    for flag, v, lo in (("--rate", args.rate, 0.0), ("--speed", args.speed, 0.0)):
        if not (math.isfinite(v) and v > lo):
            raise InputError(flag, "", f"must be a positive number, got {v}")
    for flag in ("--drop-after", "--drop-for", "--jump-at", "--jump", "--disconnect-at", "--latency"):
        v = getattr(args, flag[2:].replace("-", "_"))
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise InputError(flag, "", f"must be a number >= 0, got {v}")
    if not 0.0 <= args.nan_rate <= 1.0:
        raise InputError("--nan-rate", "", f"must be in [0, 1], got {args.nan_rate}")


def _source(path: str):
    """(scene file, problem, plan) of a plan file. A scene alone is refused: the
    robot holds the needle at the plan's insertion pose, whose roll is the frame of the bevel
    angles it is commanded in."""
    import json

    from .live_options import plan_and_problem

    if not Path(path).is_file():
        raise InputError(path, "", "file not found")
    try:
        is_plan = isinstance(json.loads(Path(path).read_text()), dict)
    except (json.JSONDecodeError, UnicodeDecodeError):
        is_plan = False
    if not is_plan:
        raise InputError(path, "", "not a plan file: the virtual needle starts at a plan's insertion pose "
                         "(plan the scene first)")
    _, scene_file, problem, plan = plan_and_problem(path, "force")
    return scene_file, problem, plan


def run(args: argparse.Namespace) -> int:
    from ..live.connection import connect
    from ..live.virtual_needle import Faults, VirtualNeedle
    from ..studies.simulations import seed_of
    from .live_options import address, listening

    _check(args)
    scene_file, problem, plan = _source(args.source)
    seed = seed_of(args.seed, 0, args.run_index)
    faults = Faults(args.drop_after, args.drop_for, args.nan_rate, args.jump_at, args.jump,
                    args.disconnect_at, args.latency / 1000.0)
    link = listening(args) if args.listen is not None else connect(*address(args.connect, "--connect"))
    u = uncertainty_of(vars(args))
    vn = VirtualNeedle.at(problem.scene, plan.start_position, plan.start_rotation, u, seed, link,
                          rate=args.rate, speed=args.speed, lockstep=args.lockstep, faults=faults,
                          tip_device=args.tip_device)
    needle = vn.needle
    t0 = time.perf_counter()
    final = None
    try:
        final = vn.serve()
    except KeyboardInterrupt:
        final = None
    finally:
        time.sleep(0.05)
        link.close()
        if args.out is not None:
            _write_truth(Path(args.out), args, scene_file, problem, plan, needle, seed,
                         time.perf_counter() - t0)
    print(f"virtual needle: {final or 'interrupted'} at depth {needle.depth:.2f} mm, "
          f"{vn.readings} readings sent")
    return 0 if final is not None else 130


def _write_truth(out: Path, args, scene_file: str, problem, plan, needle, seed: int, wall: float) -> None:
    """The true executed run in the simulation results format (one scene, one run)."""
    from .. import force
    from ..live.record import Record
    from ..simulation.run import Execution
    from ..studies.simulations import Simulation, execution_record

    sim = Simulation(scene_file, 1, 0.0, 1, "force", args.seed, args.kappa_sd, args.kappa_noise, args.phi_sd,
                     args.sensor_sd, plan=str(Path(args.source).resolve()))
    ex = Execution(needle.path(), needle.factor, needle.kappa_max)
    planned = force.bottleneck_cost(plan.curvature, plan.length, problem.params, plan.tissue)
    rec = execution_record(sim, problem, 0, args.run_index, seed, planned, ex, wall)
    rec["live"] = "virtual needle"
    Record(out).finish(sim, problem, args.source, rec)
