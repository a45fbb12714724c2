"""The needle and sensing noise options of ``simulate``, ``risk`` and ``plan`` (mm, rad)."""

from __future__ import annotations

import argparse


def add_uncertainty_arguments(parser: argparse.ArgumentParser, kappa_sd: float, kappa_noise: float,
                              phi_sd: float, sensor_sd: float) -> None:
    """``--kappa-sd``, ``--kappa-noise``, ``--phi-sd``, ``--sensor-sd`` with these defaults
    (:class:`needle_ompl.simulation.needle.Uncertainty`)."""
    parser.add_argument("--kappa-sd", type=float, default=kappa_sd, metavar="S",
                        help=f"relative sd of the needle's curvature, one factor per run "
                        f"(default {kappa_sd:g})")
    parser.add_argument("--kappa-noise", type=float, default=kappa_noise, metavar="S2",
                        help=f"relative sd of curvature noise drawn per mm of insertion "
                        f"(default {kappa_noise:g})")
    parser.add_argument("--phi-sd", type=float, default=phi_sd, metavar="RAD",
                        help=f"sd of the bevel angle after each needle rotation (default {phi_sd:g})")
    parser.add_argument("--sensor-sd", type=float, default=sensor_sd, metavar="MM",
                        help="sd of the sensed tip position per axis; tangent sd = this / 10 mm "
                        f"(default {sensor_sd:g})")
