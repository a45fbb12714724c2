"""Benchmark: ``fit --method shear-probability`` (interval-censored threshold, label error
integrated) beside the exact-value fit it replaces, on benches whose runs shear at jumps.

    .venv/bin/python scripts/bench_shear_fit.py [--repeats 20] [--runs 35] [--median 20]
        [--log-sd 0.12] [--label-sd 0.5]

Per setting, ``--repeats`` SYNTHETIC gel benches (``needle-ompl bench-data``'s generator, seeds
0..) of ``--runs`` runs, thresholds median x exp(log-sd N(0, 1)), labels off by N(0, label-sd)
mm (the runs say so in ``shear_depth_sd``), every run's true kappa_max the nominal one, and the
true force model given to both fits. Settings: the shear-double model steered in zigzag steps
(every run: non-rotating and rotating pieces of 5-15 mm in turn), a model whose tip force
changes more between the rotation states (F_p 60 / 300 mN, f_c 20 mN/mm: larger jumps), and the
paper's protocol (jumps rare). Prints, per setting and fit, the median over benches of the
fitted log-sd and median with their relative errors (median / q90 of |fitted / true - 1|), the
median share of shears at a jump of the peak f_perp, and the seconds per fit. The exact-value
fit is :func:`~needle_ompl.fitting.shear_probability.censored_mle` on
:func:`~needle_ompl.fitting.shear_probability.thresholds` (the threshold = the model's peak at
the labelled depth), what ``fit --method shear-probability`` did before.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from needle_ompl import params  # noqa: E402
from needle_ompl.fitting import gelbench  # noqa: E402
from needle_ompl.fitting.shear_probability import censored_mle, fit_shear_probability, thresholds  # noqa: E402

SHEAR_DOUBLE = params.PRESETS["shear-double"]
SETTINGS = (
    ("shear-double, zigzag", {}, 1.0),
    ("F_p 60/300, f_c 20, zigzag", {"F_p_rot": 60.0, "F_p_norot": 300.0, "f_c": 20.0}, 1.0),
    ("shear-double, paper protocol", {}, 0.0),
)


def _fits(truth: params.ForceParams, cfg: gelbench.BenchConfig, repeats: int, n: int) -> dict:
    out: dict[str, list] = {"share": [], "censored": [], "new": [], "old": [], "t_new": [], "t_old": []}
    for seed in range(repeats):
        runs = gelbench.generate(truth, n, seed, cfg)
        at = gelbench.jump_counts(runs)
        sheared = sum(at.values())
        out["share"].append(sum(at[k] for k in gelbench.JUMPS) / max(sheared, 1))
        out["censored"].append(n - sheared)
        t0 = time.perf_counter()
        p = fit_shear_probability(runs, truth.model, truth).params
        t1 = time.perf_counter()
        out["old"].append(censored_mle(*thresholds(runs, truth)))
        out["t_old"].append(time.perf_counter() - t1)
        out["new"].append((p.f_shear, p.f_shear_log_sd))
        out["t_new"].append(t1 - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--median", type=float, default=20.0, help="true threshold median (mN/mm)")
    ap.add_argument("--log-sd", type=float, default=0.12, help="true threshold log-sd")
    ap.add_argument("--label-sd", type=float, default=0.5, help="labelled-depth error sd (mm)")
    args = ap.parse_args()
    print(f"SYNTHETIC benches: {args.repeats} x {args.runs} runs, threshold median {args.median:g} mN/mm, "
          f"log-sd {args.log_sd:g}, label sd {args.label_sd:g} mm; true force model given")
    print("| setting | shears at a jump | censored | fit | log-sd (median) | log-sd error median / q90 "
          "| median (median) | median error median / q90 | s per fit |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, change, zigzag in SETTINGS:
        truth = dataclasses.replace(SHEAR_DOUBLE, f_shear=args.median, **change)
        cfg = gelbench.BenchConfig(threshold_sd=args.log_sd, kappa_sd=0.0, label_sd=args.label_sd,
                                   zigzag=zigzag)
        r = _fits(truth, cfg, args.repeats, args.runs)
        for fit, key in (("interval (new)", "new"), ("exact value (old)", "old")):
            m, s = np.array(r[key]).T
            e_s, e_m = np.abs(s / args.log_sd - 1), np.abs(m / args.median - 1)
            print(f"| {name} | {100 * np.median(r['share']):.0f} % | {np.median(r['censored']):.0f} | "
                  f"{fit} | {np.median(s):.3f} ({np.median(s) / args.log_sd:.2f}x) | "
                  f"{100 * np.median(e_s):.0f} % / {100 * np.quantile(e_s, 0.9):.0f} % | "
                  f"{np.median(m):.2f} | "
                  f"{100 * np.median(e_m):.1f} % / {100 * np.quantile(e_m, 0.9):.1f} % | "
                  f"{np.median(r['t_' + key]):.2f} |", flush=True)


if __name__ == "__main__":
    main()
