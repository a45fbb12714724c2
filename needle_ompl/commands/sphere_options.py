"""Command-line options of the random sphere protocol (``scene random-spheres``,
``experiment spheres``): the choices the paper leaves open, see
:class:`needle_ompl.scenes.random_spheres.SphereProtocol`."""

from __future__ import annotations

import argparse
from typing import Any


def add_protocol_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("sphere protocol (defaults: this project's protocol)")
    g.add_argument("--insertion-cone", type=float, metavar="RAD",
                   help="needle enters within this angle of +z (default: any direction)")
    g.add_argument("--target-direction", choices=("fixed", "free"), default="fixed",
                   help="arrive along the trivial solution's end tangent (default) or from any direction")
    g.add_argument("--trivial", choices=("arc", "line"), default="arc",
                   help="the trivial solution the spheres must block: one arc (default) or a line")
    g.add_argument("--width", type=float, default=80.0, metavar="MM",
                   help="workspace extent in x and y (default 80)")
    g.add_argument("--depth", type=float, default=118.0, metavar="MM",
                   help="length of the trivial solution, i.e. how deep the target is (default 118)")


def protocol_from_args(args: argparse.Namespace) -> Any:
    """The SphereProtocol the options describe (InputError naming a bad option)."""
    from ..scenes.random_spheres import SphereProtocol

    return SphereProtocol(args.insertion_cone, args.target_direction, args.trivial, args.width, args.depth)
