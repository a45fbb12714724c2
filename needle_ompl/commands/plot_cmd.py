"""`needle-ompl plot PLAN.json [more plans] --out DIR`: matplotlib figures of plans.

Writes, for all plans together (PNG and PDF unless ``--format``)::

    DIR/<prefix>profile.*      n(s) and f_perp(s) with segment boundaries and f_shear
    DIR/<prefix>trace.*        cost versus planning time (the plan's trace)
    DIR/<prefix>projections.*  top and side projections of the paths among the obstacles

The scene comes from ``--scene``, else the first plan's ``scene.source`` when that file
exists (obstacles are then drawn), else only the plans and their insertion site and target.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plans", nargs="+", metavar="PLAN.json", help="plan files (needle-ompl plan --out)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    parser.add_argument("--scene", help="scene YAML/JSON (default: the plan's own scene file, if present)")
    parser.add_argument("--format", default="png,pdf", help="comma-separated formats (default png,pdf)")
    parser.add_argument("--prefix", default="", help="file-name prefix, e.g. plot_")


def run(args: argparse.Namespace) -> int:
    formats = [f.strip().lower() for f in args.format.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "pdf", "svg")]
    if not formats or bad:
        raise InputError("--format", "", f"expected png, pdf or svg, got {args.format!r}")
    if any(c in args.prefix for c in "/\\"):
        raise InputError("--prefix", "", "must not contain a path separator")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError("--out", "", f"{out} is not a directory")
    from .. import scene as scene_mod
    from ..viz.colours import Markers, plan_views, read_plan, scene_for_plan

    plans = [read_plan(p) for p in args.plans]
    scene = scene_mod.load(args.scene) if args.scene else scene_for_plan(plans[0], args.plans[0])
    views = plan_views(list(zip(plans, args.plans, strict=True)))
    markers = Markers.from_scene(scene) if scene is not None else Markers.from_plan(plans[0])
    from ..viz.figures import all_figures

    out.mkdir(parents=True, exist_ok=True)
    files = all_figures(views, out, scene, markers, args.prefix, formats)
    for f in files:
        print(f)
    return 0
