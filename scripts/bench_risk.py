"""Benchmark: the risk objective against the force and length objectives, executed closed loop.

    .venv/bin/python scripts/bench_risk.py [--out out/bench_risk] [--scenes 20] [--envs 30]
        [--runs 20] [--time 2] [--anatomy-time 5] [--workers 2] [--risk-runs 200]

Noise ``--kappa-sd 0.15 --kappa-noise 0.1 --phi-sd 0.05 --sensor-sd 0.3``. Scenes: the first
``--scenes`` sphere scenes (seeds 0.. of ``--envs``) that all three objectives plan in
``--time`` s, the shipped lung phantom and the chest CT (``--anatomy-time`` s plans). Each
(scenes, arm) is one ``needle-ompl simulate`` process, ``--runs`` runs per scene, run r of
scene i with the same seed in every arm (paired runs): force (the baseline: force plans,
tree replanning every 2 mm), risk (``--cost risk``: force plans ranked by executed CVaR90, local
correction every 10 mm with the Kalman filter), window (the risk arm's plans executed by the
earlier local loop, ``--estimator window``: the estimator's baseline) and length. Per scene,
the risk and window arms' median executed peak against the limit max(1.3 x the plan's
bottleneck, bottleneck + 0.5 mN/mm), and beside them, on the risk arm's plans, two references
(``scripts/bench_estimator.py``'s loops): *factor known*, the risk arm's loop on its seeds told
each run's curvature factor before the insertion (what learning the factor from the readings
costs), and *held-out runs*, the risk arm's loop on twice as many runs after the bench's (runs
20-59 of 20: how far a 20-run median moves on the seeds alone). Then:

- P(damage): a shear threshold distribution fitted (``fit --method shear-probability``) to 35
  SYNTHETIC gel-bench runs of the scenes' force model (threshold log-sd 0.15), applied to every
  executed peak;
- ``risk``: on the first three sphere scenes' risk plans, ``risk PLAN --runs K --seed 1000``
  (timed) against ``simulate --plan PLAN --runs K --seed 2000`` (held-out seeds);
- the risk-accuracy frontier: the risk plans of the sphere scenes executed with local correction
  every 2, 5, 10 (the default) and 20 mm.

Prints the tables of the README (also ``OUT/table.md``, ``OUT/bench.json``) and writes the
figures ``OUT/risk_distributions.png`` and ``OUT/risk_frontier.png``. Rerunning continues.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_estimator import execute  # noqa: E402

from needle_ompl import params as params_mod  # noqa: E402
from needle_ompl.path import from_dict, read_json  # noqa: E402
from needle_ompl.problem import NeedleProblem  # noqa: E402
from needle_ompl.simulation.risk import cvar  # noqa: E402
from needle_ompl.studies.simulations import load_simulation, plan_file, run_seed, scene_of  # noqa: E402
from needle_ompl.viz.figures import save  # noqa: E402
from needle_ompl.viz.simulation_figures import distribution_figure  # noqa: E402

NOISE = ["--kappa-sd", "0.15", "--kappa-noise", "0.1", "--phi-sd", "0.05", "--sensor-sd", "0.3"]
ARMS = ("force", "risk", "window", "length")
ARM_COST = {"force": "force", "risk": "risk", "window": "risk", "length": "length"}
ARM_LOOP = {"force": ("--correction", "tree"), "risk": ("--correction", "local", "--estimator", "filter"),
            "window": ("--correction", "local", "--estimator", "window"), "length": ("--correction", "tree")}
"""Each arm's controller, given explicitly (the force and length baselines replan through the tree
every 2 mm; the risk objective corrects locally every 10 mm, from the filter or, the window arm,
from the earlier window fit)."""
ARM_LABEL = {"force": "force objective", "risk": "risk objective", "window": "risk plans, window loop",
             "length": "length objective"}
FRONTIER = (2.0, 5.0, 10.0, 20.0)
CLI = str(Path(sys.executable).with_name("needle-ompl"))
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def cli(*args: str, capture: bool = False) -> str:
    r = subprocess.run([CLI, *args], check=True, text=True, env=ENV,
                       stdout=subprocess.PIPE if capture else subprocess.DEVNULL)
    return r.stdout if capture else ""


def simulate(folder: Path, scene: str, args, cost: str, envs: int, budget: float, extra=()) -> list[dict]:
    cmd = ["simulate", scene, "--runs", str(args.runs), "--time", str(budget), "--cost", cost, *NOISE,
           "--workers", str(args.workers), "--out", str(folder), *extra]
    if scene == "spheres":
        cmd += ["--envs", str(envs)]
    if (folder / "simulation.json").exists():
        cmd.append("--resume")
    cli(*cmd)
    return [r for r in load_simulation(folder)[1] if r.get("planned")]


def plans_of(source: Path, folder: Path) -> None:
    """Give the simulation ``folder`` the plans of ``source`` (once), so it executes the very
    same plans."""
    if not (folder / "plans").exists():
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copytree(source / "plans", folder / "plans")


def fitted_shear(out: Path) -> params_mod.ForceParams:
    """The shear distribution fitted to 35 synthetic bench runs of the scenes' model."""
    fit = out / "shear_fit.json"
    if not fit.exists():
        truth = out / "truth.json"
        truth.write_text(json.dumps(params_mod.PRESETS["shear-double"].to_dict()))
        cli("bench-data", "--runs", "35", "--seed", "0", "--params", str(truth), "--threshold-sd", "0.15",
            "--out", str(out / "gel_bench"))
        cli("fit", str(out / "gel_bench"), "--method", "shear-probability", "--model", "double",
            "--params", str(truth), "--out", str(fit))
    return params_mod.load(fit)


def arm_stats(recs: list[dict], shear: params_mod.ForceParams) -> dict:
    err = np.array([r["target_error"] for r in recs])
    peak = np.array([r["peak_force"] for r in recs])
    nominal = np.array([r["plan_max_force"] for r in recs])
    hz = [float(np.median(1.0 / np.asarray(r["replan_times"]))) for r in recs if r["replan_times"]]
    return {"runs": len(recs), "error_median": float(np.median(err)),
            "error_q90": float(np.quantile(err, 0.9)),
            "contact": int(sum(r["contact"] for r in recs)), "peak_median": float(np.median(peak)),
            "peak_q90": float(np.quantile(peak, 0.9)), "cvar90": cvar(peak),
            "p_damage": float(np.mean([shear.p_damage(float(p)) for p in peak])),
            "peak_over_nominal": float(np.median(peak / nominal)),
            "replan_hz": float(np.median(hz)) if hz else None}


def peak_limits(recs: list[dict]) -> list[dict]:
    """Per scene: the median executed peak, the plan's bottleneck and the limit max(1.3 x it,
    it + 0.5 mN/mm)."""
    out = []
    for i in sorted({r["scene"] for r in recs}):
        rs = [r for r in recs if r["scene"] == i]
        b = float(rs[0]["plan_max_force"])
        peak = float(np.median([r["peak_force"] for r in rs]))
        limit = max(1.3 * b, b + 0.5)
        out.append({"scene": i, "bottleneck": b, "peak_median": peak, "limit": limit,
                    "within": peak <= limit})
    return out


REFERENCES = {"factor known": ("factor known", False), "held-out runs": ("filter", True)}
"""Per-scene references beside the risk arm, on its plans: (bench_estimator's loop, held out):
the bench's ``--runs`` runs, or held out: twice as many after them (runs 20-59 of 20)."""


def reference_medians(folder: Path, sim, scenes: list[int], name: str, runs: int) -> dict[int, float]:
    """Per scene: the median executed peak of the simulation ``folder``'s plans (its definition
    ``sim``) under the reference ``name`` (``REFERENCES``) with the simulation's run seeds; kept
    in ``folder/references.json``, which a rerun reads."""
    loop, held_out = REFERENCES[name]
    indices = range(runs, 3 * runs) if held_out else range(runs)
    cache = folder / "references.json"
    everything = json.loads(cache.read_text()) if cache.exists() else {}
    done = {int(k): v for k, v in everything.get(name, {}).items()}
    u = sim.uncertainty()
    for i in scenes:
        if i in done:
            continue
        scene = scene_of(sim, i)
        plan = from_dict(read_json(plan_file(folder, i)), str(plan_file(folder, i)), scene.needle.kappa_max)
        problem = NeedleProblem(scene, "force")
        done[i] = float(np.median([execute(problem, plan, u, loop, run_seed(sim, i, r))["peak"]
                                   for r in indices]))
        everything[name] = done
        cache.write_text(json.dumps(everything) + "\n")
    return {i: done[i] for i in scenes}


def per_scene_cvar_ratio(risk: list[dict], force: list[dict]) -> list[float]:
    out = []
    for i in sorted({r["scene"] for r in risk}):
        a = np.array([r["peak_force"] for r in risk if r["scene"] == i])
        b = np.array([r["peak_force"] for r in force if r["scene"] == i])
        if a.size and b.size:
            out.append(cvar(a) / cvar(b))
    return out


def risk_calibration(out: Path, folder: Path, scenes: list[int], args, shear_file: Path) -> list[dict]:
    """``risk`` (timed) against ``simulate`` on held-out seeds, on sphere scenes' risk plans."""
    rows = []
    for i in scenes:
        scene_file = out / "scenes" / f"sphere_{i}.yaml"
        scene_file.parent.mkdir(exist_ok=True)
        if not scene_file.exists():
            cli("scene", "random-spheres", "--seed", str(i), "--out", str(scene_file))
        body = json.loads((folder / "plans" / f"scene_{i}.json").read_text())
        body["scene"]["source"] = str(scene_file)
        plan = out / "scenes" / f"risk_plan_{i}.json"
        plan.write_text(json.dumps(body))
        t0 = time.perf_counter()
        block = json.loads(cli("risk", str(plan), "--runs", str(args.risk_runs), "--seed", "1000",
                               *NOISE, "--params", str(shear_file), "--workers", str(args.workers),
                               "--json", capture=True))
        wall = time.perf_counter() - t0
        sim = out / "calibration" / f"scene_{i}"
        if (sim / "simulation.json").exists():
            shutil.rmtree(sim)
        cli("simulate", str(scene_file), "--plan", str(plan), "--runs", str(args.risk_runs),
            "--seed", "2000", "--cost", "risk", *NOISE, "--workers", str(args.workers), "--out", str(sim))
        peaks = np.array([r["peak_force"] for r in load_simulation(sim)[1]])
        shear = params_mod.load(shear_file)
        rows.append({"scene": i, "risk_wall": wall, "risk_cvar": block["cvar"],
                     "simulate_cvar": cvar(peaks), "risk_p_damage": block["p_damage"],
                     "simulate_p_damage": float(np.mean([shear.p_damage(float(p)) for p in peaks]))})
    return rows


def frontier(out: Path, risk_folder: Path, args, envs: int, shear) -> list[dict]:
    rows = []
    for every in FRONTIER:
        folder = out / "frontier" / f"every_{every:g}"
        plans_of(risk_folder, folder)
        recs = simulate(folder, "spheres", args, "risk", envs, args.time, ("--replan-every", str(every)))
        s = arm_stats(recs, shear)
        s.update({"replan_every": every, "default": every == 10.0})
        rows.append(s)
    return rows


def frontier_figure(rows: list[dict], base: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    x = [r["error_q90"] for r in rows]
    y = [r["cvar90"] for r in rows]
    ax.plot(x, y, "o-", color="#2a7f62")
    for r in rows:
        ax.annotate(f"every {r['replan_every']:g} mm" + (" (default)" if r["default"] else ""),
                    (r["error_q90"], r["cvar90"]), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax.set_xlabel("target error q90 (mm)")
    ax.set_ylabel("executed peak f_perp CVaR90 (mN/mm)")
    ax.set_title("risk objective: replan interval of the local correction", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save(fig, base)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_risk"))
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--envs", type=int, default=30)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--time", type=float, default=2.0)
    ap.add_argument("--anatomy-time", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--risk-runs", type=int, default=200)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shear = fitted_shear(out)
    from needle_ompl.scenes.chest_ct import materialise

    chest = str(materialise(out / "chest_ct"))
    groups = {}
    for name, scene, envs, budget in (("spheres", "spheres", args.envs, args.time),
                                      ("lung", "lung", 1, args.anatomy_time),
                                      ("chest CT", chest, 1, args.anatomy_time)):
        recs = {}
        for arm in ARMS:
            folder = out / name.replace(" ", "_") / arm
            if arm == "window":
                plans_of(folder.with_name("risk"), folder)
            recs[arm] = simulate(folder, scene, args, ARM_COST[arm], envs, budget, ARM_LOOP[arm])
        keep = sorted(set.intersection(*({r["scene"] for r in v} for v in recs.values())))[: args.scenes]
        groups[name] = {arm: [r for r in v if r["scene"] in keep] for arm, v in recs.items()}
    report: dict = {"args": vars(args), "shear": shear.to_dict(), "groups": {}}
    lines = ["| scenes | objective | runs | target error median / q90 (mm) | contact runs | peak f_perp "
             "median / q90 / CVaR90 (mN/mm) | executed peak / plan bottleneck (median) | P(damage) | "
             "replan Hz per run (median) |", "|---|---|---|---|---|---|---|---|---|"]
    ratios, window_ratios, limits = [], [], {"risk": [], "window": [], **{k: [] for k in REFERENCES}}
    for name, g in groups.items():
        n = len({r["scene"] for r in g["force"]})
        report["groups"][name] = {arm: arm_stats(v, shear) for arm, v in g.items()}
        ratios += per_scene_cvar_ratio(g["risk"], g["force"])
        window_ratios += per_scene_cvar_ratio(g["window"], g["force"])
        for arm in ("risk", "window"):
            limits[arm] += [{"group": name, **x} for x in peak_limits(g[arm])]
        risk_folder = out / name.replace(" ", "_") / "risk"
        risk_sim, _ = load_simulation(risk_folder)
        for ref in REFERENCES:
            got = reference_medians(risk_folder, risk_sim, sorted({r["scene"] for r in g["risk"]}), ref,
                                    args.runs)
            limits[ref] += [{**x, "peak_median": got[x["scene"]], "within": got[x["scene"]] <= x["limit"]}
                            for x in limits["risk"] if x["group"] == name]
        for arm in ARMS:
            s = report["groups"][name][arm]
            hz = "-" if s["replan_hz"] is None else f"{s['replan_hz']:.0f}"
            lines.append(f"| {name} ({n}) | {arm} | {s['runs']} | {s['error_median']:.3f} / "
                         f"{s['error_q90']:.3f} | {s['contact']} | {s['peak_median']:.2f} / "
                         f"{s['peak_q90']:.2f} / {s['cvar90']:.2f} | {s['peak_over_nominal']:.2f} | "
                         f"{100 * s['p_damage']:.2f} % | {hz} |")
    for key, rs in (("cvar_ratio_risk_over_force", ratios), ("cvar_ratio_window_over_force", window_ratios)):
        report[key] = {"median": float(np.median(rs)), "scenes": len(rs),
                       "q25": float(np.quantile(rs, 0.25)), "q75": float(np.quantile(rs, 0.75))}
    report["peak_limits"] = limits
    distribution_figure({ARM_LABEL[arm]: groups["spheres"][arm] for arm in ARMS},
                        out / "risk_distributions",
                        f"spheres: {args.runs} runs per scene, kappa sd 0.15, noise 0.1/mm, bevel 0.05 rad, "
                        "sensor 0.3 mm")
    sphere_scenes = sorted({r["scene"] for r in groups["spheres"]["risk"]})
    shear_file = out / "shear_fit.json"
    report["calibration"] = risk_calibration(out, out / "spheres" / "risk", sphere_scenes[:3], args,
                                             shear_file)
    report["frontier"] = frontier(out, out / "spheres" / "risk", args, args.envs, shear)
    frontier_figure(report["frontier"], out / "risk_frontier")
    r = report["cvar_ratio_risk_over_force"]
    w = report["cvar_ratio_window_over_force"]
    lines += ["", f"executed CVaR90, risk / force objective, per scene (paired runs): median "
              f"{r['median']:.3f} (quartiles {r['q25']:.3f}-{r['q75']:.3f}) over {r['scenes']} scenes; "
              f"window loop / force: median {w['median']:.3f} (quartiles {w['q25']:.3f}-{w['q75']:.3f})", ""]
    for arm, rows in limits.items():
        over = [f"{x['group']} {x['scene']} ({x['peak_median']:.2f} > {x['limit']:.2f})"
                for x in rows if not x["within"]]
        lines.append(f"{arm}: executed peak median within max(1.3 x, +0.5 mN/mm) of the plan's bottleneck "
                     f"on {sum(x['within'] for x in rows)} of {len(rows)} scenes"
                     + (f"; over: {', '.join(over)}" if over else ""))
    cols = ("risk", "window", *REFERENCES)
    names = " / ".join(cols)
    lines += ["", f"| scene | plan bottleneck | limit | executed peak median: {names} (same plans) | "
              f"within: {names} |", "|---|---|---|---|---|"]
    for rows in zip(*(limits[c] for c in cols), strict=True):
        x = rows[0]
        lines.append(f"| {x['group']} {x['scene']} | {x['bottleneck']:.2f} | {x['limit']:.2f} | "
                     + " / ".join(f"{r['peak_median']:.2f}" for r in rows) + " | "
                     + " / ".join(("yes" if r["within"] else "**no**" if c == "risk" else "no")
                                  for c, r in zip(cols, rows, strict=True)) + " |")
    lines += ["",
              "| scene | risk wall (s) | CVaR90 risk / simulate | P(damage) risk / simulate |",
              "|---|---|---|---|"]
    for c in report["calibration"]:
        lines.append(f"| sphere {c['scene']} | {c['risk_wall']:.1f} | {c['risk_cvar']:.2f} / "
                     f"{c['simulate_cvar']:.2f} | {100 * c['risk_p_damage']:.2f} % / "
                     f"{100 * c['simulate_p_damage']:.2f} % |")
    lines += ["", "| replan every (mm) | target error median / q90 | peak median / CVaR90 | contacts | "
              "replan Hz |", "|---|---|---|---|---|"]
    for f in report["frontier"]:
        lines.append(f"| {f['replan_every']:g}{' (default)' if f['default'] else ''} | "
                     f"{f['error_median']:.3f} / {f['error_q90']:.3f} | {f['peak_median']:.2f} / "
                     f"{f['cvar90']:.2f} | {f['contact']} | {f['replan_hz']:.0f} |")
    text = "\n".join(lines)
    (out / "table.md").write_text(text + "\n")
    (out / "bench.json").write_text(json.dumps(report, indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
