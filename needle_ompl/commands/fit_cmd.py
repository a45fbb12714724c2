"""`needle-ompl fit DATA --method force|shear --model single|double --out PARAMS.json`.

Fits the force model to insertion runs (``needle-ompl/run`` files or folders of them, see
:mod:`needle_ompl.fitting.rundata`) on a seeded random ``--train-fraction`` of the runs, writes the
parameters in the ``force`` command's parameter-file form (with ``f_shear``), and ranks *all*
labelled runs by predicted shearing depth: tau_D = 1 - 2 K_D / sum D_ij with its one-sided
permutation p-value. (The paper prints tau_D = 2 - K_D / sum D_ij, an erratum: that maps
perfect order to 2, not 1.) Predicted never-shears rank after every finite depth and tie with
each other; runs without a labelled depth are left out of the ranking.

``--json`` prints one object: ``params``, ``tau_D``, ``p_value``, ``train_runs`` and details.
``--report DIR`` also writes model_forces.png, correlation.png and multifit_tau.png (the
dataset-size study: for each fitting-set size, ``--study-repeats`` random fits, tau_D over all
runs, on ``--workers`` processes) and report.json.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import params as params_mod
from ..errors import InputError
from ..fitting import dataset_study, force_fit, least_squares, methods, ranking, rundata, shear_fit
from ..path import write_json_atomic

TAU_NOTE = ("tau_D = 1 - 2 K_D / sum D_ij (the paper's printed 2 - K_D / sum D_ij is an erratum); "
            "predicted ties count half a discordant pair, never-shears rank last")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", nargs="+", help="run files (needle-ompl/run JSON) or folders of them")
    parser.add_argument("--method", required=True, choices=methods.METHODS,
                        help="fit on measured insertion force or on labelled shearing depth")
    parser.add_argument("--model", required=True, choices=least_squares.MODELS)
    parser.add_argument("--train-fraction", type=float, default=1.0,
                        help="fraction of the runs to fit on, drawn with --seed (default 1: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--out", required=True, help="parameter file to write (JSON)")
    parser.add_argument("--report", metavar="DIR", help="write the figures and report.json here")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--f-shear", type=float, default=shear_fit.DEFAULT_F_SHEAR,
                        help="fixed f_shear of shear fits (mN/mm, default 17.6; force fits estimate it)")
    parser.add_argument("--kappa-max", type=float, default=None, help="default: the runs' kappa_max")
    parser.add_argument("--params", metavar="PARAMS.json",
                        help="shear-probability: the force model (e.g. a force fit's file; "
                        "default: a shear fit of the same runs)")
    parser.add_argument("--curvature", choices=("commanded", "labelled"), default="commanded",
                        help="segment curvature the model sees (labelled falls back to commanded)")
    parser.add_argument("--starts", type=int, default=None,
                        help="optimiser starts (default 2 force, 3 shear)")
    parser.add_argument("--permutations", type=int, default=ranking.DEFAULT_PERMUTATIONS,
                        help="Monte Carlo permutations of the p-value (exact for <= 8 runs)")
    parser.add_argument("--study-sizes", default="all", help="report: comma-separated sizes or 'all'")
    parser.add_argument("--study-repeats", type=int, default=10, help="report: fits per size")
    parser.add_argument("--workers", type=int, default=2, help="report: processes for the study")
    parser.add_argument("--report-run", default=None, help="report: run to plot (default: a fitting run)")


def _positive(name: str, value: float | None, upper: float | None = None) -> None:
    if value is None:
        return
    if not (math.isfinite(value) and value > 0 and (upper is None or value <= upper)):
        bound = "" if upper is None else f" and <= {upper:g}"
        raise InputError(name, "", f"must be > 0{bound}, got {value}")


def _check_args(args: argparse.Namespace) -> None:
    _positive("--train-fraction", args.train_fraction, 1.0)
    _positive("--f-shear", args.f_shear)
    _positive("--kappa-max", args.kappa_max)
    for name in ("starts", "permutations", "study_repeats", "workers"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise InputError(f"--{name.replace('_', '-')}", "", f"must be >= 1, got {value}")


def _sizes(spec: str, n: int) -> list[int] | None:
    if spec == "all":
        return None
    try:
        return [int(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        raise InputError("--study-sizes", "",
                         f"expected 'all' or comma-separated integers, got {spec!r}") from None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    runs = rundata.load_runs(args.data)
    n = len(runs)
    sizes = _sizes(args.study_sizes, n) if args.report else None
    if args.train_fraction < 1.0:
        k = max(1, round(args.train_fraction * n))
        idx = np.sort(np.random.default_rng(args.seed).choice(n, k, replace=False))
    else:
        idx = np.arange(n)
    train = [runs[i] for i in idx]
    kw: dict[str, Any] = {"kappa_max": args.kappa_max, "seed": args.seed, "curvature": args.curvature}
    if args.starts is not None:
        kw["starts"] = args.starts
    if args.method in ("shear", "shear-probability"):
        kw["f_shear"] = args.f_shear
    if args.params is not None:
        if args.method != "shear-probability":
            raise InputError("--params", "", "goes with --method shear-probability")
        kw["params"] = params_mod.load(args.params)
    res = methods.fit(train, args.method, args.model, **kw)
    pred = shear_fit.predict_shear_depths(runs, res.params, args.curvature)
    true, p = ranking.labelled_pairs([r.shear_depth for r in runs], pred)
    tr = ranking.permutation_test(true, p, n_permutations=args.permutations, seed=args.seed)
    synthetic = any(r.synthetic for r in runs)
    label = f"{args.method}-{args.model}"
    out_params = {**res.params.to_dict(), "name": f"fit-{label}"}
    result = {
        "params": res.params.to_dict(), "tau_D": _finite(tr.tau_D), "p_value": _finite(tr.p_value),
        "train_runs": list(res.train_runs), "method": args.method, "model": args.model,
        "n_runs": n, "n_ranked": tr.n, "p_value_method": "exact" if tr.exact else "monte-carlo",
        "n_permutations": tr.n_permutations, "p_value_normal": _finite(tr.p_normal),
        "tau_D_definition": TAU_NOTE, "synthetic_data": synthetic,
        "never_shear_predicted": int(np.sum(~np.isfinite(pred))),
        "fit": {"cost": res.cost, "rms": res.rms, "residuals": res.n_residuals, "nfev": res.nfev,
                "starts": res.starts, "success": res.success, "message": res.message,
                "seconds": round(res.seconds, 4), "curvature": args.curvature,
                "active_bounds": list(res.active_bounds)},
        "runs": [{"name": r.name, "train": r.name in set(res.train_runs),
                  "labelled_shear_depth": r.shear_depth, "predicted_shear_depth": _finite(d)}
                 for r, d in zip(runs, pred, strict=True)],
    }
    report = _report(args, runs, res, pred, tr.tau_D, sizes, kw) if args.report else None
    write_json_atomic(args.out, out_params)
    if report is not None:
        result["report"] = report
    if args.json:
        print(json.dumps(result))
    else:
        _print_text(result, args.out)
    return 0


def _report(args, runs, res, pred, tau, sizes, kw) -> dict[str, Any]:
    from ..viz import fit_figures

    label = f"{args.method}-{args.model}"
    train = np.array([r.name in set(res.train_runs) for r in runs])
    pick = [r for r in runs if r.name == args.report_run]
    if args.report_run is not None and not pick:
        raise InputError("--report-run", "", f"no run named {args.report_run!r}")
    candidates = [r for r, t in zip(runs, train, strict=True) if t and r.n_samples] or runs
    show = pick[0] if pick else max(candidates, key=lambda r: (r.shear_depth is not None,
                                                               r.rotation_time.size if r.rotation_time
                                                               is not None else 0))
    study_kw = {k: v for k, v in kw.items() if k != "seed"}
    study = dataset_study.dataset_size_study(runs, [(args.method, args.model)], sizes=sizes,
                                       repeats=args.study_repeats, seed=args.seed, workers=args.workers,
                                       **study_kw)
    out = Path(args.report)
    out.mkdir(parents=True, exist_ok=True)
    synthetic = any(r.synthetic for r in runs)
    depth_show = float(pred[runs.index(show)])
    lab_mask = np.array([r.shear_depth is not None for r in runs])
    forces = force_fit.predict_forces(show, res.params, args.curvature)
    files = [
        fit_figures.model_forces(show, [(label, forces, depth_show)], out / "model_forces.png"),
        fit_figures.correlation([(label, np.array([r.shear_depth for r in runs], float)[lab_mask],
                                  pred[lab_mask], train[lab_mask], tau)], out / "correlation.png", synthetic),
        fit_figures.multifit_tau(study.sizes, {label: study.quartiles(label)}, out / "multifit_tau.png",
                                 study.repeats, synthetic),
    ]
    q = study.quartiles(label)
    report = {"figures": [str(f) for f in files], "run_shown": show.name,
              "study": {"sizes": list(study.sizes), "repeats": study.repeats, "seconds": study.seconds,
                        "median_tau_D": [_finite(x) for x in q[:, 1]],
                        "lower_quartile": [_finite(x) for x in q[:, 0]],
                        "upper_quartile": [_finite(x) for x in q[:, 2]]}}
    write_json_atomic(out / "report.json", report)
    return report


def _print_text(r: dict[str, Any], out: str) -> None:
    p = r["params"]
    names = [k for k in p if k not in ("model", "kappa_max")]
    tag = "  [SYNTHETIC data]" if r["synthetic_data"] else ""
    print(f"{r['method']}-fitted {r['model']} model on {len(r['train_runs'])} of {r['n_runs']} runs{tag}")
    for k in names:
        print(f"  {k:<14} {p[k]:.6g}")
    tau = "n/a" if r["tau_D"] is None else f"{r['tau_D']:.4f}"
    pv = "n/a" if r["p_value"] is None else f"{r['p_value']:.3g}"
    pn = "" if r["p_value_normal"] is None else f"; normal approximation {r['p_value_normal']:.2g}"
    print(f"tau_D {tau} over {r['n_ranked']} labelled runs, p = {pv} ({r['p_value_method']}, "
          f"{r['n_permutations']} orders{pn}); {r['never_shear_predicted']} predicted never to shear")
    print(f"  {TAU_NOTE}")
    for note in r["fit"]["active_bounds"]:
        print(f"  note: {note}" + ("" if "constraint" in note else " (not identified by these data)"))
    print(f"wrote {out}" + (f" and {len(r['report']['figures'])} figures" if "report" in r else ""))
