"""`needle-ompl steer PLAN.json`: drive a needle along a plan from a live OpenIGTLink stream.

    steer PLAN.json (--tracker HOST:PORT | --listen PORT) [--robot HOST:PORT] [--tip-device NAME]
          [--registration FILE] [--tracking-timeout S] [--target-tolerance MM]
          [the noise and controller options of simulate] [--seed K --run R] [--out RUN_DIR]
    steer --replay RUN_DIR

Tip readings come from ``--tracker`` (a PLUS Server, 3D Slicer, ``needle-ompl virtual-needle``)
or from whoever connects to ``--listen``; commands go to ``--robot`` (default: the same
connection). The protocol (devices, JSON, frames, units) is :mod:`needle_ompl.live.devices`
and :mod:`needle_ompl.live.payloads`; the loop :mod:`needle_ompl.live.session`. Exit 0 when the
estimate reaches the target (within ``--target-tolerance``), 1 when the run aborts (the reason
printed), 130 after Ctrl-C (a final hold sent, the record kept).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..errors import InputError
from .live_options import add_link_arguments, add_seed_arguments
from .noise_options import add_execution_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN.json", nargs="?", help="the plan to execute (its scene file "
                        "must exist)")
    parser.add_argument("--tracker", metavar="HOST:PORT", help="connect to the tip tracker here")
    add_link_arguments(parser, "tracker")
    parser.add_argument("--robot", metavar="HOST:PORT",
                        help="send commands to the robot here (default: the tracker's connection)")
    parser.add_argument("--tip-device", default="NeedleTipToReference", metavar="NAME",
                        help="TRANSFORM carrying the tip frame, z the needle's axis (default "
                        "NeedleTipToReference)")
    parser.add_argument("--target-device", metavar="NAME", help="POINT or TRANSFORM of a moving target (RAS "
                        "mm); the loop corrects toward where it is (locally)")
    parser.add_argument("--registration", metavar="FILE", help="tracker reference to RAS: a Slicer linear "
                        "transform (ITK .tfm/.txt, LPS) or a 4x4 in JSON (default: identity)")
    parser.add_argument("--tracking-timeout", type=float, default=0.25, metavar="S",
                        help="hold when no reading is accepted for this long (default 0.25)")
    parser.add_argument("--target-tolerance", type=float, default=2.0, metavar="MM",
                        help="done (exit 0) when the insertion ends with the estimate this close to the "
                        "target (default 2)")
    add_execution_arguments(parser)
    add_seed_arguments(parser)
    parser.add_argument("--out", metavar="RUN_DIR", help="record every message, estimate and command here "
                        "(the simulation results format: view --simulation RUN_DIR)")
    parser.add_argument("--replay", metavar="RUN_DIR", help="feed a record's readings to the controller "
                        "offline and check that it gives the recorded commands")


def run(args: argparse.Namespace) -> int:
    if args.replay is not None:
        from ..live.replay import replay

        same, text = replay(Path(args.replay))
        print(text)
        return 0 if same else 1
    from ..live.steer import steer_from_args

    if args.plan is None:
        raise InputError("steer", "PLAN.json", "give the plan to execute (or --replay RUN_DIR)")
    t0 = time.monotonic()
    outcome, out = steer_from_args(args)
    why = ", ".join(f"{k} {v}" for k, v in sorted(outcome.rejected.items()))
    print(f"{outcome.state}: {outcome.reason}; {outcome.holds} holds, "
          f"{sum(outcome.rejected.values())} readings rejected" + (f" ({why})" if why else "")
          + f"; {time.monotonic() - t0:.1f} s" + (f"; record {out}" if out else ""))
    if outcome.reason == "interrupted":
        return 130
    return 0 if outcome.state == "done" else 1
