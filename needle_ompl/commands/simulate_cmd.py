"""`needle-ompl simulate SCENE`: execute plans under curvature and sensing uncertainty, with
force-aware replanning from the sensed tip (or open loop), many runs, resumable.

    simulate SCENE.yaml|lung|spheres --runs N (--time T | --plan PLAN.json) [--envs E]
             [--kappa-sd S] [--kappa-noise S2] [--phi-sd A] [--sensor-sd E] [--replan-every D]
             [--replan-time R] [--cost force|length|risk] [--loop closed|open | --open-loop]
             [--correction local|tree] [--estimator window|filter] [--seed K]
             [--workers W | --scheduler ADDR] --out DIR [--resume]

The noise and controller options and their defaults are ``risk``'s and ``plan --risk-runs``'
(:mod:`.noise_options`).
``lung`` is the shipped lung phantom, ``spheres`` the paper's random sphere scenes (``--envs``
of them, seeds K + i). DIR gets ``plans/``, ``results.jsonl`` (a record per run, kept on Ctrl-C),
``summary.json`` and ``paths.png`` (executed insertions over the plan of scene 0).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .noise_options import add_execution_arguments, describe, execution_from_args
from .sphere_options import add_protocol_arguments, protocol_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", metavar="SCENE", help="scene file, 'lung' (the shipped phantom) or "
                        "'spheres' (the random sphere generator, --envs scenes)")
    parser.add_argument("--runs", type=int, required=True, help="simulated insertions per scene")
    parser.add_argument("--time", type=float, default=None,
                        help="seconds for each scene's initial plan (required unless --plan)")
    parser.add_argument("--envs", type=int, default=1, help="sphere scenes (with 'spheres'; default 1)")
    parser.add_argument("--cost", choices=("force", "length", "risk"), default="force",
                        help="objective of the initial plan and of every replan (default force); risk: "
                        "the force plan of least executed CVaR90 under this noise, when its lead over the "
                        "best nominal plan is sure")
    add_execution_arguments(parser)
    parser.add_argument("--plan", metavar="PLAN.json", help="execute this plan instead of planning "
                        "(a scene file only)")
    parser.add_argument("--seed", type=int, default=0, help="seed of plans and runs (default 0)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address")
    parser.add_argument("--out", required=True, metavar="DIR")
    parser.add_argument("--resume", action="store_true", help="continue the simulation in DIR")
    add_protocol_arguments(parser)


def simulation_from_args(args: argparse.Namespace):
    from ..studies.simulations import SPHERES, Simulation
    from .experiment_cmd import default_lung_scene

    scene = {"lung": default_lung_scene()}.get(args.scene, args.scene)
    if scene != SPHERES:
        scene = str(Path(scene).resolve())
    protocol = protocol_from_args(args).changes() if scene == SPHERES else None
    if args.time is None and args.plan is None:
        raise InputError("--time", "", "required unless --plan gives the plan")
    ex = execution_from_args(args)
    return Simulation(scene, args.runs, args.time if args.time is not None else 1.0, args.envs, args.cost,
                      args.seed, ex["kappa_sd"], ex["kappa_noise"], ex["phi_sd"], ex["sensor_sd"],
                      ex["replan_every"], ex["replan_time"], ex["loop"] == "open", protocol,
                      None if args.plan is None else str(Path(args.plan).resolve()), ex["correction"],
                      ex["estimator"])


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..path import read_json
    from ..studies.simulations import load_simulation, plan_file, run_simulation, scene_of
    from ..viz.simulation_figures import paths_figure

    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", "", f"must be >= 1, got {args.workers}")
    sim = simulation_from_args(args)
    out = Path(args.out)
    s = run_simulation(sim, out, resume=args.resume, workers=args.workers, scheduler=args.scheduler)
    _, records = load_simulation(out)
    runs = [r for r in records if r["scene"] == 0 and r.get("planned")]
    figure = None
    if runs:
        plan_points = np.asarray(read_json(plan_file(out, 0)).get("points") or np.zeros((0, 3)))
        label = f"executed ({'open' if sim.open_loop else 'closed'} loop)"
        figure = paths_figure(scene_of(sim, 0), plan_points, {label: runs}, out / "paths")[0]
    if not s["runs"]:
        print(f"no run executed ({s['unplanned']} without an initial plan); summary {out / 'summary.json'}")
        return 1
    te, pf = s["target_error"], s["peak_force"]
    hz = s["replan_hz"]
    print(f"{s['runs']} runs ({'open' if sim.open_loop else 'closed'} loop, {sim.cost} cost): target error "
          f"median {te['median']:.3f} mm, q90 {te['q90']:.3f}, max {te['max']:.3f}; contact in "
          f"{s['collisions']['contact']}, margin in {s['collisions']['margin']}; peak f_perp median "
          f"{pf['median']:.3f} mN/mm, CVaR90 {pf['cvar90']:.3f}"
          + ("" if s["sheared"] is None else f"; sheared {100 * s['sheared']:.0f} %")
          + ("" if hz is None else f"; replanning {hz['median']:.0f} Hz median, {hz['min']:.0f} Hz min")
          + f"; {describe(s['noise'])}" + above_shear_flag(s["plans_above_shear"], sim.envs))
    print(f"summary {out / 'summary.json'}" + (f"; figure {figure}" if figure else ""))
    return 0


def above_shear_flag(above: list[dict] | None, scenes: int) -> str:
    """'' when no executed plan's own bottleneck passes the shear threshold median; else the one
    plan's flag (:func:`.risk_cmd.above_shear`) or how many of the scenes' plans do."""
    from .risk_cmd import above_shear

    if not above:
        return ""
    if scenes == 1:
        a = above[0]
        return "; " + above_shear(a["plan_max_force"], a["f_shear"], a["plan_p_damage"])
    which = ", ".join(str(a["scene"]) for a in above)
    return f"; {len(above)} of {scenes} plans above the shear threshold median (scenes {which})"
