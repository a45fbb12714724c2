"""The noise and controller options of ``simulate``, ``risk`` and ``plan --risk-runs``, defined
once with one set of defaults (:mod:`needle_ompl.simulation.defaults`), and the one line that
names what an execution ran.

An execution (:func:`execution_from_args`) is a dict with the fields of a risk block's ``noise``
(``kappa_sd``, ``kappa_noise``, ``phi_sd``, ``sensor_sd``; ``loop``, ``correction``,
``replan_every`` mm, ``replan_time`` s); the same dict gives the same runs in every command.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from typing import Any

from ..errors import InputError
from ..simulation import defaults

NOISE_FLAGS = {"kappa_sd": "--kappa-sd", "kappa_noise": "--kappa-noise", "phi_sd": "--phi-sd",
               "sensor_sd": "--sensor-sd"}
"""Uncertainty field -> its option."""
_NOISE_HELP = {
    "kappa_sd": ("S", "relative sd of the needle's curvature, one factor per run"),
    "kappa_noise": ("S2", "relative sd of curvature noise drawn per mm of insertion"),
    "phi_sd": ("RAD", "sd of the bevel angle after each needle rotation"),
    "sensor_sd": ("MM", "sd of the sensed tip position per axis; tangent sd = this / 10 mm"),
}
_CORRECTION_HELP = ("closed loop: first correct the rest of the plan locally, its curvature where the "
                    "shaft is least loaded, searching the tree only when that fails (local), or replan "
                    "through the tree every time (tree)")


def add_noise_arguments(parser: argparse.ArgumentParser) -> None:
    """``--kappa-sd``, ``--kappa-noise``, ``--phi-sd``, ``--sensor-sd``
    (:class:`needle_ompl.simulation.needle.Uncertainty`)."""
    for name, flag in NOISE_FLAGS.items():
        metavar, text = _NOISE_HELP[name]
        parser.add_argument(flag, type=float, default=defaults.NOISE[name], metavar=metavar,
                            help=f"{text} (default {defaults.NOISE[name]:g})")


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """``--loop`` (``--open-loop``), ``--correction``, ``--estimator``, ``--replan-every``,
    ``--replan-time``."""
    parser.add_argument("--loop", choices=("closed", "open"), default=defaults.LOOP,
                        help=f"closed: correct from the sensed tip; open: execute the plan unchanged "
                        f"(default {defaults.LOOP})")
    parser.add_argument("--open-loop", dest="loop", action="store_const", const="open",
                        help="the same as --loop open")
    parser.add_argument("--correction", choices=("tree", "local"), default=defaults.CORRECTION,
                        help=f"{_CORRECTION_HELP} (default {defaults.CORRECTION})")
    every = ", ".join(f"{v:g} with {k} correction" for k, v in defaults.REPLAN_EVERY.items())
    parser.add_argument("--replan-every", type=float, default=None, metavar="MM",
                        help=f"closed loop: insertion between replans (default {every})")
    parser.add_argument("--estimator", choices=("window", "filter"), default=None,
                        help="closed loop's estimate: a fit of the last readings at each replan (window), "
                        "or a Kalman filter over every reading whose corrections are only the part of the "
                        "predicted miss it is sure of (filter); default: filter with local correction, "
                        "window with the tree")
    parser.add_argument("--replan-time", type=float, default=defaults.REPLAN_TIME, metavar="S",
                        help="closed loop: longest tree replan; past it the previous plan is kept "
                        f"(default {defaults.REPLAN_TIME:g})")


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    """The noise and the controller options."""
    add_noise_arguments(parser)
    add_controller_arguments(parser)


def execution_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The execution the options ask for (module docstring); not yet checked."""
    every = args.replan_every if args.replan_every is not None else defaults.REPLAN_EVERY[args.correction]
    return {**{name: getattr(args, name) for name in NOISE_FLAGS}, "loop": args.loop,
            "correction": args.correction, "replan_every": every, "replan_time": args.replan_time,
            "estimator": args.estimator}


def uncertainty_of(values: Mapping[str, Any]):
    """The :class:`needle_ompl.simulation.needle.Uncertainty` of the noise fields of ``values``
    (an execution, or ``vars(args)``)."""
    from ..simulation.needle import Uncertainty

    return Uncertainty(**{name: values[name] for name in NOISE_FLAGS})


def check_noise(values: Mapping[str, Any]) -> None:
    """One-line InputError naming the first noise option (of ``values``, e.g. ``vars(args)``) that
    is not a number >= 0 (:meth:`needle_ompl.simulation.needle.Uncertainty.check`)."""
    uncertainty_of(values).check()


def loop_of(execution: Mapping[str, Any]):
    """The controller (:class:`needle_ompl.simulation.controller.Loop`) of an execution, its
    replan interval and time checked to be positive."""
    from ..simulation.controller import Loop

    for flag, name in (("--replan-every", "replan_every"), ("--replan-time", "replan_time")):
        if not (math.isfinite(execution[name]) and execution[name] > 0):
            raise InputError(flag, "", f"must be a positive number, got {execution[name]}")
    return Loop(execution["replan_every"], execution["replan_time"], execution["loop"] == "open",
                execution["correction"] == "local", execution["estimator"])


def describe(execution: Mapping[str, Any]) -> str:
    """``noise: kappa-sd 0.15 kappa-noise 0.1 phi-sd 0.05 sensor-sd 0.3; controller: local
    correction every 10 mm`` (the controller ``open loop``, or ``tree replanning every 2 mm, at
    most 0.1 s each``)."""
    noise = " ".join(f"{flag[2:]} {execution[name]:g}" for name, flag in NOISE_FLAGS.items())
    if execution["loop"] == "open":
        controller = "open loop"
    elif execution["correction"] == "local":
        controller = f"local correction every {execution['replan_every']:g} mm"
    else:
        controller = (f"tree replanning every {execution['replan_every']:g} mm, at most "
                      f"{execution['replan_time']:g} s each")
    return f"noise: {noise}; controller: {controller}"


def defaults_table() -> str:
    """The defaults as the Markdown table of docs/simulation.md (a test compares the two)."""
    rows = [(f"`{flag}`", f"{defaults.NOISE[name]:g}", _NOISE_HELP[name][1])
            for name, flag in NOISE_FLAGS.items()]
    rows += [("`--loop`", defaults.LOOP, "closed: correct from the sensed tip (open, `--open-loop`: "
              "execute the plan unchanged)"),
             ("`--correction`", defaults.CORRECTION, "correct the rest of the plan locally, searching "
              "the tree only when that fails (tree: replan through the tree every time)")]
    rows += [(f"`--replan-every`, {k} correction", f"{v:g} mm", "insertion between replans")
             for k, v in defaults.REPLAN_EVERY.items()]
    rows.append(("`--replan-time`", f"{defaults.REPLAN_TIME:g} s", "longest tree replan"))
    lines = ["| option | default | what |", "|---|---|---|"]
    lines += [f"| {option} | {value} | {what} |" for option, value, what in rows]
    return "\n".join(lines)
