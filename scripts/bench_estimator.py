"""Benchmark: the closed loop's estimator, the window fit against the Kalman filter, over the
sensor's noise, with references that know the state and the frontier's single-correction bound.

    .venv/bin/python scripts/bench_estimator.py PLANS_DIR [--scenes 0 2 3] [--runs 12]
        [--sd 0.1 0.3 0.5] [--accuracy 0.1 0.2 0.3 0.5 0.75 1] [--out out/bench_estimator]

PLANS_DIR holds ``scene_<i>.json``, plans of the sphere scene i (a ``simulate spheres --cost
risk`` folder's ``plans/``). Noise ``--kappa-sd 0.15 --kappa-noise 0.1 --phi-sd 0.05`` and
each ``--sd``; run r of scene i has the seed of ``simulate`` (SeedSequence([0, i, r])), so
every loop meets the same needle and sensor noise (paired runs). Loops: *window* (today's
local loop: a window fit per replan, correction to the target every 10 mm), *filter* (the
filter loop, :class:`needle_ompl.simulation.estimator.TipFilter`), and three references:
*true state*, the filter loop's decisions taken from the true tip frame and factor at every
replan (what perfect readings would allow this loop; the future curvature noise stays unknown),
*factor known*, the filter loop told the run's factor before the insertion (a needle calibrated
in this very tissue; the tip is still estimated from the readings: the filter loop's excess over
it is what learning the factor while the loaded base goes in costs), and *known f*: the plan
commanded with the run's true factor and never corrected: its excess over the plan's
bottleneck is what the per-millimetre curvature noise alone puts on this plan (no controller
can foresee it), its target error what the needle misses by without correction.
And the frontier's *bound* (:mod:`needle_ompl.simulation.correction_bound`), per run and
accuracy ``--accuracy`` a: the cheapest single correction that meets the target within a from
the true state, at a depth where the readings know the miss to a.

Per (sd, loop): executed peak minus the plan's bottleneck (median, q90 over the runs of all
scenes) and the target error (median, q90); per (sd, a): the bound's excess (median, q90 over
the runs it exists for, and how many); ``OUT/estimator.json``, ``OUT/table.md``,
``OUT/estimator_frontier.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from needle_ompl import force  # noqa: E402
from needle_ompl.path import from_dict, read_json  # noqa: E402
from needle_ompl.problem import NeedleProblem  # noqa: E402
from needle_ompl.scenes.random_spheres import random_spheres_scene  # noqa: E402
from needle_ompl.simulation.controller import LOCAL_REPLAN_EVERY, Controller, Loop  # noqa: E402
from needle_ompl.simulation.correction_bound import run_bound  # noqa: E402
from needle_ompl.simulation.needle import Uncertainty  # noqa: E402
from needle_ompl.simulation.outcome import outcome  # noqa: E402
from needle_ompl.simulation.plant import SimulatedNeedle, run_streams  # noqa: E402
from needle_ompl.simulation.run import drive  # noqa: E402
from needle_ompl.studies.simulations import seed_of  # noqa: E402
from needle_ompl.viz.figures import save  # noqa: E402

LOOPS = ("window", "filter", "true state", "factor known", "known f")


class TrueStateController(Controller):
    """The filter loop's decisions taken from the true tip frame, factor and bevel offset at
    every replan (an estimate with no error: the future curvature noise stays unknown)."""

    def __init__(self, needle: SimulatedNeedle, *args) -> None:
        super().__init__(*args)
        self.needle = needle

    def _update_estimate(self) -> bool:
        n = self.needle
        self.filter.assume(n.p, n.R, n.factor, n.phi_true - n.phi_cmd)
        return super()._update_estimate()


def execute(problem: NeedleProblem, plan, u: Uncertainty, loop: str, seed: int) -> dict:
    """One run of ``loop`` (module docstring): executed peak, target error, contact, replans."""
    streams = run_streams(seed)
    needle = SimulatedNeedle(problem.scene, plan.start_position, plan.start_rotation, u, streams.needle,
                             streams.sensor)
    local = Loop(LOCAL_REPLAN_EVERY, local=True, estimator="window" if loop == "window" else "filter")
    if loop == "known f":
        ctl = Controller(problem, plan, u, Loop(open_loop=True), streams.replanner)
        ctl.factor = needle.factor
    elif loop == "true state":
        ctl = TrueStateController(needle, problem, plan, u, local, streams.replanner)
    else:
        ctl = Controller(problem, plan, u, local, streams.replanner)
        if loop == "factor known":
            ctl.filter.assume(plan.start_position, plan.start_rotation, needle.factor, 0.0)
            ctl.factor = needle.factor
    drive(ctl, needle)
    _, m = outcome(problem, needle.path(), shear=False)
    times = [r.time for r in ctl.replans]
    return {"peak": m["peak_force"], "error": m["target_error"], "contact": m["contact"],
            "corrections": sum(r.outcome in ("corrected", "new") for r in ctl.replans),
            "hz": float(np.median(1.0 / np.array(times))) if times else None}


def figure(rows: list[dict], bounds: list[dict], base: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sds = sorted({r["sd"] for r in rows})
    fig, axes = plt.subplots(1, len(sds), figsize=(4.2 * len(sds), 4.0), sharey=True, squeeze=False)
    colours = {"window": "#b5482a", "filter": "#2a7f62", "true state": "#3b5fa8",
               "factor known": "#8a5fb5", "known f": "#777777"}
    for ax, sd in zip(axes[0], sds, strict=True):
        for loop in LOOPS:
            r = next(x for x in rows if x["sd"] == sd and x["loop"] == loop)
            ax.plot([r["error_median"]], [r["excess_median"]], "o", color=colours[loop],
                    label=f"{loop} (median)")
            ax.plot([r["error_q90"]], [r["excess_q90"]], "^", color=colours[loop], mfc="none",
                    label=f"{loop} (q90)")
        bs = [b for b in bounds if b["sd"] == sd and b["excess_median"] is not None]
        ax.plot([b["accuracy"] for b in bs], [b["excess_median"] for b in bs], "k-", lw=1.5,
                label="bound at accuracy a (median)")
        ax.plot([b["accuracy"] for b in bs], [b["excess_q90"] for b in bs], "k--", lw=1.0,
                label="bound at accuracy a (q90)")
        ax.set_title(f"sensor sd {sd:g} mm", fontsize=9)
        ax.set_xlabel("target error / accuracy a (mm)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("executed peak f_perp - plan bottleneck (mN/mm)")
    axes[0][0].legend(fontsize=6.5, loc="upper right")
    fig.suptitle("closed-loop estimators against the single-correction bound; known f: no correction",
                 fontsize=9)
    fig.tight_layout()
    save(fig, base)
    plt.close(fig)


def bound_rows(cases, u: Uncertainty, runs: int,
               accuracies: tuple[float, ...]) -> tuple[list[dict], list[dict]]:
    """The bound per run and accuracy, and its median / q90 excess over the plan per accuracy."""
    per_run = []
    for i, problem, plan, bottleneck in cases:
        for r in range(runs):
            got = run_bound(problem, plan, u, seed_of(0, i, r), accuracies)
            per_run += [{"scene": i, "run": r, "sd": u.sensor_sd, "accuracy": a,
                         "excess": None if v is None else v - bottleneck} for a, v in got.items()]
    rows = []
    for a in accuracies:
        ex = np.array([x["excess"] for x in per_run if x["accuracy"] == a and x["excess"] is not None])
        rows.append({"sd": u.sensor_sd, "accuracy": a, "runs": int(ex.size),
                     "of": sum(x["accuracy"] == a for x in per_run),
                     "excess_median": float(np.median(ex)) if ex.size else None,
                     "excess_q90": float(np.quantile(ex, 0.9)) if ex.size else None})
    return rows, per_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plans")
    ap.add_argument("--scenes", type=int, nargs="+", default=None)
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--sd", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    ap.add_argument("--accuracy", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.5, 0.75, 1.0])
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_estimator"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = []
    for f in sorted(Path(args.plans).glob("scene_*.json")):
        i = int(f.stem.split("_")[1])
        body = read_json(f)
        if (args.scenes is not None and i not in args.scenes) or not body.get("segments"):
            continue
        scene = random_spheres_scene(i)
        plan = from_dict(body, str(f), scene.needle.kappa_max)
        cases.append((i, NeedleProblem(scene, "force"), plan,
                      force.bottleneck_cost(plan.curvature, plan.length, scene.force_model, plan.tissue)))
    rows, runs, bounds, bound_runs = [], [], [], []
    for sd in args.sd:
        u = Uncertainty(0.15, 0.1, 0.05, sd)
        got, per_run = bound_rows(cases, u, args.runs, tuple(args.accuracy))
        bounds += got
        bound_runs += per_run
        for b in got:
            print(json.dumps(b), flush=True)
        for loop in LOOPS:
            recs = []
            for i, problem, plan, bottleneck in cases:
                for r in range(args.runs):
                    rec = execute(problem, plan, u, loop, seed_of(0, i, r))
                    rec.update({"scene": i, "run": r, "sd": sd, "loop": loop, "bottleneck": bottleneck})
                    recs.append(rec)
            excess = np.array([x["peak"] - x["bottleneck"] for x in recs])
            err = np.array([x["error"] for x in recs])
            hz = [x["hz"] for x in recs if x["hz"] is not None]
            row = {"sd": sd, "loop": loop, "runs": len(recs),
                   "excess_median": float(np.median(excess)), "excess_q90": float(np.quantile(excess, 0.9)),
                   "error_median": float(np.median(err)), "error_q90": float(np.quantile(err, 0.9)),
                   "contacts": int(sum(x["contact"] for x in recs)),
                   "corrections": float(np.mean([x["corrections"] for x in recs])),
                   "replan_hz_min": float(min(hz)) if hz else None}
            rows.append(row)
            runs += recs
            print(json.dumps(row), flush=True)
    (out / "estimator.json").write_text(json.dumps({"rows": rows, "runs": runs, "bounds": bounds,
                                                    "bound_runs": bound_runs}, indent=1) + "\n")
    figure(rows, bounds, out / "estimator_frontier")
    lines = ["| sensor sd (mm) | loop | excess over plan median / q90 (mN/mm) | target error median / q90 "
             "(mm) | contacts | corrections per run |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['sd']:g} | {r['loop']} | {r['excess_median']:.2f} / {r['excess_q90']:.2f} | "
                     f"{r['error_median']:.3f} / {r['error_q90']:.3f} | {r['contacts']} | "
                     f"{r['corrections']:.1f} |")
    lines += ["", "| sensor sd (mm) | accuracy a (mm) | bound's excess over plan median / q90 (mN/mm) | runs "
              "with a single correction within a |", "|---|---|---|---|"]
    for b in bounds:
        med = "-" if b["excess_median"] is None else f"{b['excess_median']:.2f} / {b['excess_q90']:.2f}"
        lines.append(f"| {b['sd']:g} | {b['accuracy']:g} | {med} | {b['runs']} of {b['of']} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
