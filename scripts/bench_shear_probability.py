"""Benchmark: how well ``fit --method shear-probability`` recovers a known threshold spread,
against the number of runs.

    .venv/bin/python scripts/bench_shear_probability.py [--log-sd 0.2] [--repeats 20]
        [--sizes 10,20,35,70] [--model double] [--kappa-sd 0.0]

Per size, ``--repeats`` synthetic gel benches (seeds 0..) with the shear-double preset's force
model and thresholds f_shear exp(log-sd N(0, 1)); each fitted with the true force model given
(as ``--params``) and, for the paper's 35 runs, also jointly (shear fit first). Prints the
median and 90th percentile of |fitted / true - 1| for the log-sd and the median, and the time
per fit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from needle_ompl import params  # noqa: E402
from needle_ompl.fitting.gelbench import BenchConfig, simulate_run  # noqa: E402
from needle_ompl.fitting.shear_probability import fit_shear_probability  # noqa: E402


def bench(seed: int, n: int, cfg: BenchConfig, truth: params.ForceParams):
    rng = np.random.default_rng(seed)
    return [simulate_run(truth, cfg, rng, f"gel_{i:03d}") for i in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log-sd", type=float, default=0.2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--sizes", default="10,20,35,70")
    ap.add_argument("--model", default="double", choices=("single", "double"))
    ap.add_argument("--kappa-sd", type=float, default=0.0, help="bench per-run kappa_max sd (1/mm)")
    args = ap.parse_args()
    truth = params.PRESETS[f"shear-{args.model}"]
    cfg = BenchConfig(kappa_sd=args.kappa_sd, threshold_sd=args.log_sd)
    print(f"true median {truth.f_shear} mN/mm, log-sd {args.log_sd}; {args.repeats} benches per size")
    print("| runs | fit | log-sd error median / q90 | median error median / q90 | s per fit |")
    print("|---|---|---|---|---|")
    for n in (int(x) for x in args.sizes.split(",")):
        modes = [("given", truth)] + ([("joint", None)] if n == 35 else [])
        for mode, given in modes:
            e_sd, e_m, secs = [], [], []
            for seed in range(args.repeats):
                runs = bench(seed, n, cfg, truth)
                t0 = time.perf_counter()
                res = fit_shear_probability(runs, args.model, given)
                secs.append(time.perf_counter() - t0)
                e_sd.append(abs(res.params.f_shear_log_sd / args.log_sd - 1.0))
                e_m.append(abs(res.params.f_shear / truth.f_shear - 1.0))
            q = [100 * f(e) for e in (e_sd, e_m) for f in (np.median, lambda v: np.quantile(v, 0.9))]
            print(f"| {n} | {mode} | {q[0]:.0f} % / {q[1]:.0f} % | {q[2]:.1f} % / {q[3]:.1f} % | "
                  f"{np.median(secs):.2f} |")


if __name__ == "__main__":
    main()
