"""Command modules: each defines ``add_arguments(parser)`` and ``run(args) -> exit code``.

:data:`COMMANDS` names them without importing them, so ``needle-ompl --help`` and
``--version`` load no numerical library; only the command that runs is imported.
"""

COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("bench_cmd", "benchmark planners with ompl.tools.Benchmark; write logs and an SQLite database"),
    "bench-data": ("bench_data_cmd",
                   "write SYNTHETIC gel-phantom insertion runs generated from known parameters (for fit)"),
    "experiment": ("experiment_cmd",
                   "force planner vs length planner over many scenes (parallel, resumable), and its report"),
    "export": ("export_cmd", "send a plan to 3D Slicer: markups curve with f_perp, needle surface model"),
    "fit": ("fit_cmd",
            "fit the force model to insertion runs by insertion force or by labelled shearing depth"),
    "force": ("force_cmd", "evaluate the shaft-to-tissue forces along a path or plan file"),
    "plan": ("plan_cmd",
             "plan a needle insertion on a scene (backward RG-RRT or an OMPL planner, Algorithm 1)"),
    "plot": ("plot_cmd", "write figures of plans: force profiles, cost versus time, projections (PNG, PDF)"),
    "refine": ("refine_cmd", "locally optimise a plan's arcs (curvatures, bend angles, lengths) for its "
               "cost, keeping it valid"),
    "risk": ("risk_cmd", "the distribution of a plan's executed peak shaft force under needle and sensing "
             "noise: CVaR, P(damage), P(contact), target error"),
    "scene": ("scene_cmd", "generate a scene file (random-spheres, from-segmentation, lung-phantom, "
                           "chest-ct) or derive vessels from a CT"),
    "simulate": ("simulate_cmd", "execute plans under curvature and sensing uncertainty, replanning for "
                 "shaft force from the sensed tip (or open loop); many runs, resumable"),
    "virtual-needle": ("virtual_needle_cmd", "the simulated needle and tracker behind OpenIGTLink, for "
                       "steer without hardware (lockstep equals simulate; faults on request)"),
    "warm": ("warm_cmd", "compile every kernel the commands run, in parallel, into numba's cache "
             "(once after installing; scripts/setup.sh runs it)"),
    "steer": ("steer_cmd", "drive a needle along a plan from a live OpenIGTLink stream (tracker in, robot "
              "commands out), with the closed loop of simulate"),
    "view": ("view_cmd", "show plans in a 3-D viewer (live in the browser, or a static HTML file)"),
}
"""Command name -> (module under this package, one-line help)."""
