"""`needle-ompl view PLAN.json [more plans]`: live meshcat viewer, or a static HTML file.

``--simulation DIR [--run R ...] [--scene-index I]`` adds a simulation's scene I: its initial
plan and the executed insertions of runs R (default run 0) beside it, on that scene.

Without ``--html``: start a viewer server on 127.0.0.1, print its URL, open a browser (unless
``--no-browser`` or no display) and serve until Ctrl-C (or ``--hold`` seconds); the server
is stopped on the way out. With ``--html OUT``: write one self-contained page (works from
``file://``) and exit; no server is started and no browser opened.

The scene (obstacles, bounds) comes from ``--scene``, else from the first plan's
``scene.source`` when that file exists, else only the plans and their insertion site and
target are drawn.

``--image CT.nrrd|CT.nii.gz`` adds the image's three orthogonal slices through the target
(:mod:`needle_ompl.viz.image_planes`), in a grey window (``--image-window LO,HI``; default
-1000..400 HU for a CT); the viewer crops them to the corridor it frames, draws them
translucent and shows the axial one first. The image is read and cut before any server starts: a missing,
unreadable or not 3-D image, or one that does not hold the target, is an InputError (exit 2).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plans", nargs="*", metavar="PLAN.json", help="plan files (needle-ompl plan --out)")
    parser.add_argument("--simulation", metavar="DIR", help="a needle-ompl simulate folder: show a "
                        "scene's initial plan and executed runs")
    parser.add_argument("--run", type=int, action="append", metavar="R", dest="show_runs",
                        help="executed run to show with --simulation (repeatable; default 0)")
    parser.add_argument("--scene-index", type=int, default=0, metavar="I",
                        help="scene of --simulation (default 0)")
    parser.add_argument("--scene", help="scene YAML/JSON (default: the plan's own scene file, if present)")
    parser.add_argument("--html", metavar="OUT.html", help="write a self-contained HTML file and exit")
    parser.add_argument("--no-browser", action="store_true", help="do not open a browser (live viewer)")
    parser.add_argument("--hold", type=float, metavar="SECONDS",
                        help="serve for this long, then exit (default: until Ctrl-C)")
    parser.add_argument("--port", type=int, default=0,
                        help="web port on 127.0.0.1 (default 0: any free port; a busy port is an error)")
    parser.add_argument("--colour", choices=("f_perp", "n"), default="f_perp",
                        help="colour the needle by f_perp(s) (default) or n(s) first")
    parser.add_argument("--frames", type=int, default=40,
                        help="insertion animation frames (default 40; 0: no animation)")
    parser.add_argument("--play", action="store_true", help="play the insertion animation on load")
    parser.add_argument("--scale-max", type=float, metavar="F",
                        help="top of the colour scale (default: the largest value shown)")
    parser.add_argument("--tube-radius", type=float, metavar="MM",
                        help="drawn needle radius (default: diameter/2 + clearance)")
    parser.add_argument("--no-tree", action="store_true",
                        help="do not draw a search tree the plan carries (its 'tree' edges)")
    parser.add_argument("--image", metavar="CT.nrrd|CT.nii.gz",
                        help="draw this image's three orthogonal slices through the target (RAS mm)")
    parser.add_argument("--image-window", metavar="LO,HI",
                        help="grey window of --image (default: -1000,400 for a CT, else the "
                             "1st..99th percentile)")


def _check(args: argparse.Namespace) -> None:
    if not args.plans and args.simulation is None:
        raise InputError("view", "", "give plan files, --simulation DIR, or both")
    if args.simulation is None and (args.show_runs is not None or args.scene_index != 0):
        raise InputError("--run" if args.show_runs is not None else "--scene-index", "", "needs --simulation")
    if args.hold is not None and not (math.isfinite(args.hold) and args.hold >= 0):
        raise InputError("--hold", "", f"must be a non-negative number of seconds, got {args.hold}")
    if not 0 <= args.port <= 65535:
        raise InputError("--port", "", f"must be 0..65535, got {args.port}")
    if not 0 <= args.frames <= 400:
        raise InputError("--frames", "", f"must be 0..400, got {args.frames}")
    for name in ("scale_max", "tube_radius"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError("--" + name.replace("_", "-"), "", f"must be positive, got {value}")
    if args.html is not None:
        from ..validate import output_folder

        output_folder(Path(args.html).parent, "--html")
    if args.image_window is not None and args.image is None:
        raise InputError("--image-window", "", "needs --image")


def _window(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError("--image-window", "", f"expected LO,HI, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise InputError("--image-window", "", f"expected finite LO < HI, got {text!r}")
    return lo, hi


def _planes(image: str, window: tuple[float, float] | None, scene: Any, plan: dict[str, Any]) -> tuple:
    """The image's three slices through the target (the scene's, else the plan's)."""
    from ..viz.image_planes import orthogonal_planes, read_image
    from ..viz.meshcat_scene import Markers

    target = (Markers.from_scene(scene) if scene is not None else Markers.from_plan(plan)).target
    return tuple(orthogonal_planes(read_image(image), target, window))


def run(args: argparse.Namespace) -> int:
    _check(args)
    from .. import scene as scene_mod
    from ..viz.colours import plan_views, read_plan, scene_for_plan
    from ..viz.live import view_plans
    from ..viz.meshcat_scene import Markers, ViewOptions

    window = _window(args.image_window)
    pairs = [(read_plan(p), p) for p in args.plans]
    sim_scene = None
    if args.simulation is not None:
        from ..studies.simulation_views import simulation_plans

        more, sim_scene = simulation_plans(Path(args.simulation), args.scene_index, args.show_runs or [0])
        pairs += more
    plans, sources = [p for p, _ in pairs], [s for _, s in pairs]
    if args.scene:
        scene = scene_mod.load(args.scene)
    else:
        scene = sim_scene if sim_scene is not None else scene_for_plan(plans[0], sources[0])
    planes = () if args.image is None else _planes(args.image, window, scene, plans[0])
    options = ViewOptions(quantity=args.colour, frames=args.frames, play=args.play,
                          scale_max=args.scale_max, tube_radius=args.tube_radius,
                          show_tree=not args.no_tree, planes=planes)
    if args.html is not None:
        from ..viz.static import write_html

        views = plan_views(pairs, spacing=1.0)
        markers = None if scene is not None else Markers.from_plan(plans[0])
        title = f"needle-ompl: {', '.join(v.label for v in views)}"
        size, _ = write_html(args.html, views, scene, markers, options, title)
        print(f"wrote {args.html} ({size / 1e6:.2f} MB)")
        return 0
    from ..viz.server import ServerError

    try:
        return view_plans(plans, scene, sources=sources, options=options,
                          open_browser=not args.no_browser, hold=args.hold, port=args.port)
    except ServerError as exc:
        raise InputError("--port" if args.port else "viewer", "", str(exc)) from None
