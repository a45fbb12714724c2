"""A ``steer`` run from its options: the links, the controller, the session, the record."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..path import NeedlePath
from ..simulation.arcs import merged_segments
from ..simulation.controller import Controller
from ..simulation.plant import run_streams
from ..simulation.run import Execution
from ..studies.simulations import Simulation, execution_record, seed_of
from . import devices
from .connection import Link, connect
from .inbox import Inbox
from .record import Record
from .registration import read_registration
from .session import Outcome, Session, SteerOptions


def estimated_execution(ctl: Controller) -> Execution:
    """What the controller knows of the executed shaft: its commanded steps with the final
    curvature-factor estimate, from the insertion pose."""
    steps = np.array(ctl.commanded).reshape(-1, 3)
    path = NeedlePath(*merged_segments(steps[:, 0] * ctl.factor, steps[:, 1], steps[:, 2]),
                      ctl.plan.start_position, ctl.plan.start_rotation)
    return Execution(path, ctl.factor, ctl.scene.needle.kappa_max * ctl.factor, ctl.replans, ctl.factor,
                     ctl.stopped)


def _links(args: argparse.Namespace, tip_device: str) -> tuple[Link, Link, list[Link]]:
    """The tracker's and the robot's links, one inbox; messages of other devices are skipped
    and counted (``unknown_device`` in the record's link statistics)."""
    from ..commands.live_options import address, listening

    if (args.tracker is None) == (args.listen is None):
        raise InputError("--tracker", "", "give --tracker HOST:PORT or --listen PORT (one of them)")
    inbox = Inbox(latest=(tip_device,))
    known = {"inbox": inbox, "devices": {tip_device, devices.ROBOT_STATE} | (
        {args.target_device} if args.target_device else set())}
    if args.tracker is not None:
        host, port = address(args.tracker, "--tracker")
        tracker = connect(host, port, **known)
    else:
        tracker = listening(args, **known)
    robot = tracker
    if args.robot is not None:
        host, port = address(args.robot, "--robot")
        robot = connect(host, port, **known)
    return tracker, robot, [tracker] if robot is tracker else [tracker, robot]


def steer_from_args(args: argparse.Namespace) -> tuple[Outcome, Path | None]:
    from ..commands.live_options import plan_and_problem
    from ..commands.noise_options import check_noise, execution_from_args, loop_of, uncertainty_of

    check_noise(vars(args))
    if not (args.tracking_timeout > 0 and args.target_tolerance > 0):
        raise InputError("--tracking-timeout", "", "the timeout and the tolerance must be positive")
    execution = execution_from_args(args)
    loop, correction = loop_of(execution), execution["correction"]
    _, scene_file, problem, path = plan_and_problem(args.plan, "force")
    registration = read_registration(args.registration)
    u = uncertainty_of(vars(args))
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and any(out.iterdir()):
        raise InputError(str(out), "", "the record folder exists and is not empty")
    seed = seed_of(args.seed, 0, args.run_index)
    controller = Controller(problem, path, u, loop, run_streams(seed).replanner)
    sim = Simulation(scene_file, 1, 0.0, 1, "force", args.seed, args.kappa_sd, args.kappa_noise,
                     args.phi_sd, args.sensor_sd, loop.replan_every, loop.replan_time, loop.open_loop, None,
                     str(Path(args.plan).resolve()), correction)
    record = Record(out)
    record.event("start", seed=seed, run=args.run_index, tip_device=args.tip_device,
                 registration=registration)
    tracker, robot, links = _links(args, args.tip_device)
    t0 = time.perf_counter()
    outcome: Outcome | None = None
    try:
        options = SteerOptions(args.tip_device, args.tracking_timeout, args.target_tolerance, registration,
                               args.target_device)
        outcome = Session(controller, tracker, robot, options, record).run()
        time.sleep(0.05)  # let the final hold and status leave before the links close
    finally:
        for link in links:
            record.event("link", name=link.name, **link.stats().__dict__)
            link.close()
        rec = execution_record(sim, problem, 0, args.run_index, seed, controller.plan_cost,
                               estimated_execution(controller), time.perf_counter() - t0)
        rec.update({"live": True, "state": controller_state(outcome)})
        record.finish(sim, problem, args.plan, rec)
    return outcome, out


def controller_state(outcome: Outcome | None) -> dict[str, object]:
    if outcome is None:
        return {"state": "aborted", "reason": "interrupted"}
    return {"state": outcome.state, "reason": outcome.reason, "holds": outcome.holds,
            "rejected": outcome.rejected}

