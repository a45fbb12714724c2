"""Benchmark: what closing the loop buys, and force- vs length-objective replanning.

    .venv/bin/python scripts/bench_simulate.py [--out out/bench_simulate] [--scenes 20] [--runs 20]
        [--envs 30] [--time 1] [--lung-time 5] [--kappa-sd 0.15] [--sensor-sd 0.3] [--workers 2]

On the first ``--scenes`` sphere scenes of the random generator (seeds 0.. of ``--envs``) that
both objectives plan, and on the shipped lung phantom, ``--runs`` runs each: ``needle-ompl
simulate`` closed loop with the force and the length objective, and the same plans open loop
(the open-loop folders get the closed-loop folders' ``plans/``), all with the same run seeds, so
every run meets the same needle and sensor noise in all four. The noise is a per-run curvature
factor and tip sensing only, the controller tree replanning every 2 mm (``BASELINE``: the
options are given, not the commands' defaults). Each configuration is one CLI
process (resumable: rerunning continues). Prints the table of the README's Performance section
(also ``OUT/table.md``, ``OUT/bench.json``) and writes the figures ``OUT/*_distributions.png``
and ``OUT/*_paths.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from needle_ompl.simulation.risk import cvar  # noqa: E402
from needle_ompl.studies.simulations import load_simulation, plan_file, scene_of  # noqa: E402
from needle_ompl.viz.simulation_figures import distribution_figure, paths_figure  # noqa: E402

CONFIGS = (("force", "closed"), ("force", "open"), ("length", "closed"), ("length", "open"))


BASELINE = ["--kappa-noise", "0", "--phi-sd", "0", "--correction", "tree"]
"""What this benchmark measured before the commands' defaults became the risk study's protocol:
no per-mm curvature noise, exact bevel angles, tree replanning every 2 mm."""


def simulate(folder: Path, scene: str, args: argparse.Namespace, cost: str, loop: str, envs: int,
             time_budget: float) -> None:
    """One configuration through the CLI (continued if the folder holds part of it)."""
    cmd = [str(Path(sys.executable).with_name("needle-ompl")), "simulate", scene, "--runs", str(args.runs),
           "--time", str(time_budget), "--cost", cost, "--kappa-sd", str(args.kappa_sd),
           "--sensor-sd", str(args.sensor_sd), *BASELINE, "--workers", str(args.workers),
           "--out", str(folder)]
    if scene == "spheres":
        cmd += ["--envs", str(envs)]
    if loop == "open":
        cmd.append("--open-loop")
        closed = folder.with_name(f"{cost}_closed")
        if not (folder / "plans").exists():
            shutil.copytree(closed / "plans", folder / "plans")
    if (folder / "simulation.json").exists():
        cmd.append("--resume")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)


def group_stats(recs: list[dict]) -> dict:
    err = np.array([r["target_error"] for r in recs])
    peak = np.array([r["peak_force"] for r in recs])
    run_hz = [float(np.median(1.0 / np.asarray(r["replan_times"]))) for r in recs if r["replan_times"]]
    sheared = [r["shear_depth"] is not None for r in recs]
    return {
        "runs": len(recs),
        "target_error": {"median": float(np.median(err)), "q90": float(np.quantile(err, 0.9)),
                         "max": float(err.max())},
        "contact": int(sum(r["contact"] for r in recs)), "margin": int(sum(r["margin"] for r in recs)),
        "peak_force": {"median": float(np.median(peak)), "q90": float(np.quantile(peak, 0.9)),
                       "cvar90": cvar(peak)},
        "sheared": None if recs[0]["f_shear"] is None else float(np.mean(sheared)),
        "run_hz": None if not run_hz else {"median": float(np.median(run_hz)), "min": float(min(run_hz))},
    }


def paired_ratio(force_recs: list[dict], length_recs: list[dict]) -> dict:
    """Median over (scene, run) of length-objective peak f_perp / force-objective peak f_perp."""
    by = {(r["scene"], r["run"]): r["peak_force"] for r in force_recs}
    ratios = [r["peak_force"] / by[(r["scene"], r["run"])] for r in length_recs
              if (r["scene"], r["run"]) in by and by[(r["scene"], r["run"])] > 0]
    return {"median": float(np.median(ratios)), "q25": float(np.quantile(ratios, 0.25)),
            "q75": float(np.quantile(ratios, 0.75)), "pairs": len(ratios)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_simulate"))
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--envs", type=int, default=30)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--time", type=float, default=1.0, help="initial planning time per sphere scene")
    ap.add_argument("--lung-time", type=float, default=5.0, help="initial planning time on the lung scene")
    ap.add_argument("--kappa-sd", type=float, default=0.15)
    ap.add_argument("--sensor-sd", type=float, default=0.3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"args": vars(args)}
    lines = ["| scenes | objective | loop | runs | target error median / q90 / max (mm) | contact / margin "
             "runs | peak f_perp median / q90 / CVaR90 (mN/mm) | P(shear) | replan Hz per run: "
             "median / min |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, scene, envs, budget in (("spheres", "spheres", args.envs, args.time),
                                      ("lung", "lung", 1, args.lung_time)):
        records = {}
        for cost, loop in CONFIGS:
            folder = out / name / f"{cost}_{loop}"
            simulate(folder, scene, args, cost, loop, envs, budget)
            records[(cost, loop)] = [r for r in load_simulation(folder)[1] if r.get("planned")]
        both = sorted({r["scene"] for r in records[("force", "closed")]}
                      & {r["scene"] for r in records[("length", "closed")]})[: args.scenes]
        chosen = {k: [r for r in v if r["scene"] in both] for k, v in records.items()}
        stats = {f"{c}_{lp}": group_stats(v) for (c, lp), v in chosen.items()}
        stats["scenes"] = both
        stats["force_vs_length"] = {lp: paired_ratio(chosen[("force", lp)], chosen[("length", lp)])
                                    for lp in ("closed", "open")}
        report[name] = stats
        for (cost, loop) in CONFIGS:
            s = stats[f"{cost}_{loop}"]
            te, pf, hz = s["target_error"], s["peak_force"], s["run_hz"]
            shear = "-" if s["sheared"] is None else f"{100 * s['sheared']:.0f} %"
            lines.append(f"| {name} ({len(both)}) | {cost} | {loop} | {s['runs']} | {te['median']:.3f} / "
                         f"{te['q90']:.3f} / {te['max']:.2f} | {s['contact']} / {s['margin']} | "
                         f"{pf['median']:.2f} / {pf['q90']:.2f} / {pf['cvar90']:.2f} | {shear} | "
                         + ("-" if hz is None else f"{hz['median']:.0f} / {hz['min']:.0f}") + " |")
        distribution_figure({f"{c} objective, {lp} loop": v for (c, lp), v in chosen.items()},
                            out / f"{name}_distributions",
                            f"{name}: {args.runs} runs per scene, kappa sd {args.kappa_sd}, "
                            f"sensor sd {args.sensor_sd} mm")
        sim, _ = load_simulation(out / name / "force_closed")
        first = both[0]
        pts = np.asarray(json.loads(plan_file(out / name / "force_closed", first).read_text())["points"])
        runs = {f"force objective, {lp} loop": [r for r in chosen[("force", lp)] if r["scene"] == first]
                for lp in ("closed", "open")}
        paths_figure(scene_of(sim, first), pts, runs, out / f"{name}_paths")
    ratio_lines = [f"force vs length objective, executed peak f_perp (length / force, median over paired "
                   f"runs): {n} closed loop {report[n]['force_vs_length']['closed']['median']:.2f} "
                   f"(Q {report[n]['force_vs_length']['closed']['q25']:.2f}-"
                   f"{report[n]['force_vs_length']['closed']['q75']:.2f}), open loop "
                   f"{report[n]['force_vs_length']['open']['median']:.2f}" for n in ("spheres", "lung")]
    text = "\n".join(lines + [""] + ratio_lines)
    (out / "table.md").write_text(text + "\n")
    (out / "bench.json").write_text(json.dumps(report, indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
