"""Benchmark and paper-style study of the model fits on SYNTHETIC gel-bench runs.

    .venv/bin/python scripts/bench_fit.py [--runs 35] [--train 12] [--seed 0] [--repeats 10]
                                          [--workers 2] [--sizes all] [--docs docs] [--json OUT]

1. Generates ``--runs`` synthetic runs (needle_ompl.fitting.gelbench, default protocol and noise) from
   known double-model parameters.
2. Times one fit of each of the four models (force/shear x single/double) on ``--train``
   seeded random runs (median of 3), and prints the fitted parameters against the truth with
   tau_D and its p-value over all runs (the paper's Table 1 on synthetic data).
3. Runs the dataset-size study (every size 1 .. n-1, ``--repeats`` fits each, four models) on
   ``--workers`` processes, timed, and prints the median tau_D table.
4. Writes docs/fit_model_forces.png, docs/fit_correlation.png and docs/fit_multifit_tau.png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from needle_ompl.fitting import dataset_study, force_fit, gelbench, methods, ranking, shear_fit
from needle_ompl.params import ForceParams
from needle_ompl.viz import fit_figures

TRUTH = ForceParams.double(0.02, 80.0, 170.0, 0.20, 0.25, 48.0, 12.0)
NAMES = ("F_p_rot", "F_p_norot", "mu_rot", "mu_norot", "f_c", "f_shear")


def converged_at(sizes, median, tol=0.01):
    """Smallest size from which every median stays within ``tol`` of the largest size's."""
    final = median[-1]
    for i in range(len(sizes)):
        if np.all(np.abs(median[i:] - final) <= tol):
            return int(sizes[i])
    return int(sizes[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=35)
    ap.add_argument("--train", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sizes", default="all")
    ap.add_argument("--docs", default="docs")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    docs = Path(args.docs)
    docs.mkdir(parents=True, exist_ok=True)

    runs = gelbench.generate(TRUTH, args.runs, args.seed)
    labels = np.array([np.nan if r.shear_depth is None else r.shear_depth for r in runs])
    idx = np.sort(np.random.default_rng(args.seed).choice(len(runs), args.train, replace=False))
    train = [runs[i] for i in idx]
    n_samples = sum(r.n_samples for r in train)
    sheared = int(np.isfinite(labels).sum())
    print(f"SYNTHETIC bench: {len(runs)} runs ({sheared} sheared), truth {TRUTH.to_dict()}")
    print(f"single fits on {len(train)} runs, {n_samples} force samples "
          f"({n_samples / len(train):.0f} per run)\n")

    out: dict = {"truth": TRUTH.to_dict(), "runs": len(runs), "train": [r.name for r in train],
                 "samples": n_samples, "fits": {}}
    fits = {}
    print("| model | time (s) | " + " | ".join(NAMES) + " | tau_D | p |")
    print("|---|---|" + "---|" * (len(NAMES) + 2))
    truth_depths = shear_fit.predict_shear_depths(runs, TRUTH)
    tau_truth = ranking.tau_d(*ranking.labelled_pairs(labels, truth_depths))
    print("| truth | | " + " | ".join(f"{getattr(TRUTH, k):.4g}" for k in NAMES) + f" | {tau_truth:.3f} | |")
    for method, model in dataset_study.STUDY_SPECS:
        label = f"{method}-{model}"
        times, res = [], None
        for _ in range(3):
            res = methods.fit(train, method, model)
            times.append(res.seconds)
        fits[label] = res
        pred = shear_fit.predict_shear_depths(runs, res.params)
        tr = ranking.permutation_test(*ranking.labelled_pairs(labels, pred), seed=args.seed)
        t = statistics.median(times)
        print(f"| {label} | {t:.3f} | " + " | ".join(f"{getattr(res.params, k):.4g}" for k in NAMES)
              + f" | {tr.tau_D:.3f} | {tr.p_value:.0e} ({tr.p_normal:.1e}) |")
        out["fits"][label] = {"seconds": t, "params": res.params.to_dict(), "tau_D": tr.tau_D,
                              "p_value": tr.p_value, "p_normal": tr.p_normal, "nfev": res.nfev,
                              "active_bounds": list(res.active_bounds), "pred": pred.tolist()}
    for label, res in fits.items():
        if res.active_bounds:
            print(f"  {label}: " + "; ".join(res.active_bounds))

    sizes = None if args.sizes == "all" else [int(x) for x in args.sizes.split(",")]
    study = dataset_study.dataset_size_study(runs, dataset_study.STUDY_SPECS, sizes=sizes,
                                             repeats=args.repeats, seed=args.seed, workers=args.workers)
    n_fits = len(study.sizes) * args.repeats * len(dataset_study.STUDY_SPECS)
    print(f"\ndataset-size study: {n_fits} fits (sizes {study.sizes[0]}..{study.sizes[-1]}, {args.repeats} "
          f"each, 4 models) in {study.seconds:.1f} s on {args.workers} workers\n")
    show = [d for d in (1, 2, 4, 8, 12, 16, 20, 25, 30) if d in study.sizes] + [study.sizes[-1]]
    show = sorted(set(show))
    print("median tau_D [interquartile range] over the fits at each size d; 'within 0.01 from' is the "
          "smallest d from which every median stays within 0.01 of the median at the largest d\n")
    print("| model | " + " | ".join(f"d={d}" for d in show) + " | within 0.01 from |")
    print("|---|" + "---|" * (len(show) + 1))
    out["study"] = {"sizes": list(study.sizes), "seconds": study.seconds, "repeats": args.repeats}
    quart = {}
    for label in study.tau:
        q = study.quartiles(label)
        quart[label] = q
        cols = [q[study.sizes.index(d)] for d in show]
        conv = converged_at(study.sizes, q[:, 1])
        print(f"| {label} | " + " | ".join(f"{c[1]:.3f} [{c[2] - c[0]:.3f}]" for c in cols) + f" | {conv} |")
        out["study"][label] = {"q": q.tolist(), "converged_at": conv}
    last = study.sizes[-1]
    print(f"\nmedian tau_D at d={last} (quartiles): " + ", ".join(
        f"{k} {q[-1, 1]:.3f} ({q[-1, 0]:.3f}-{q[-1, 2]:.3f})" for k, q in quart.items()))

    duty_runs = [r for r in train if any(s.rotation == "duty-cycled" for s in r.segments) and r.shear_depth]
    shown = duty_runs[0] if duty_runs else train[0]
    curves = [(k, force_fit.predict_forces(shown, fits[k].params),
               float(shear_fit.predict_shear_depths([shown], fits[k].params)[0]))
              for k in ("force-single", "force-double")]
    fit_figures.model_forces(shown, curves, docs / "fit_model_forces.png")
    lab = np.isfinite(labels)
    mask = np.isin(np.arange(len(runs)), idx)
    fit_figures.correlation([(k, labels[lab], np.array(out["fits"][k]["pred"])[lab], mask[lab],
                              out["fits"][k]["tau_D"]) for k in fits], docs / "fit_correlation.png", True)
    fit_figures.multifit_tau(study.sizes, quart, docs / "fit_multifit_tau.png", args.repeats, True)
    print(f"\nfigures: {docs}/fit_model_forces.png ({shown.name}), fit_correlation.png, fit_multifit_tau.png")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - t0:.1f} s")
