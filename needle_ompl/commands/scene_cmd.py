"""`needle-ompl scene <generator>`: write a scene file from a scene plugin."""

from __future__ import annotations

import argparse
from pathlib import Path

from .. import scene as scene_mod
from ..errors import InputError

NAME = "scene"
HELP = "generate a scene file (random-spheres)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="generator", required=True, metavar="GENERATOR")
    rs = sub.add_parser("random-spheres", help="the paper's random sphere scene for a seed")
    rs.add_argument("--seed", type=int, required=True)
    rs.add_argument("--force-model", default="shear-double", help="preset name")
    rs.add_argument("--out", required=True, metavar="SCENE.yaml")
    rs.set_defaults(make=_random_spheres)


def _random_spheres(args: argparse.Namespace) -> scene_mod.Scene:
    from ..params import PRESETS
    from ..scenes.random_spheres import random_spheres_scene

    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    if args.force_model not in PRESETS:
        raise InputError("--force-model", "", f"unknown preset {args.force_model!r}")
    return random_spheres_scene(args.seed, force_model=args.force_model)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if not out.parent.exists():
        raise InputError("--out", "", f"directory {out.parent} does not exist")
    scene = args.make(args)
    scene_mod.save(out, scene)
    print(f"wrote {out}: {scene.name}, {len(scene.obstacles)} obstacles")
    return 0
