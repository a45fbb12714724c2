"""`needle-ompl bench-data --runs N --seed S --params PARAMS.json --out DIR`: SYNTHETIC runs.

Writes ``N`` gel-phantom insertion runs generated from known parameters (see
:mod:`needle_ompl.fitting.gelbench`) as ``needle-ompl/run`` files that ``needle-ompl fit`` reads as
they are, plus ``bench-manifest.json`` (the truth, skipped by the loader) and a README.txt.
The data are synthetic, and every file says so. The summary says how many runs sheared and
which share of them did so at a jump of the peak f_perp (where the tip force changes). The
folder is built aside and renamed into place; an existing DIR is replaced only if it holds a
previous bench-data output.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

from .. import params
from ..errors import InputError
from ..fitting import gelbench, rundata
from ..path import read_json, write_json_atomic

MANIFEST = "bench-manifest.json"
README = "README.txt"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = gelbench.BenchConfig()
    parser.add_argument("--runs", type=int, default=35, help="number of runs (default 35)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--params", required=True,
                        help="true parameters: parameter JSON (with f_shear) or a preset name")
    parser.add_argument("--out", required=True, help="output folder of run files")
    parser.add_argument("--force-noise", type=float, default=d.force_noise, help="sensor noise sd (mN)")
    parser.add_argument("--kappa-sd", type=float, default=d.kappa_sd, help="per-run kappa_max sd (1/mm)")
    parser.add_argument("--threshold-sd", type=float, default=None,
                        help="log-sd of the per-run shearing threshold, f_shear x exp(sd N(0, 1)) (default: "
                        f"the parameters' f_shear_log_sd, else {d.threshold_sd})")
    parser.add_argument("--label-sd", type=float, default=d.label_sd, help="labelled-depth error sd (mm)")
    parser.add_argument("--length", type=float, default=d.length, help="commanded insertion length (mm)")
    parser.add_argument("--speed", type=float, default=d.speed, help="insertion speed (mm/s)")
    parser.add_argument("--rate", type=float, default=d.rate, help="force sensor rate (Hz)")
    parser.add_argument("--zigzag", type=float, default=d.zigzag,
                        help="share of runs steered in steps: non-rotating and rotating pieces of 5-15 mm "
                        "in turn after the first straight one (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _is_bench_dir(out: Path) -> bool:
    m = out / MANIFEST
    if not m.is_file():
        return False
    try:
        obj = read_json(m)
    except InputError:
        return False
    if not (isinstance(obj, dict) and obj.get("format") == rundata.MANIFEST_FORMAT):
        return False
    allowed = {MANIFEST, README} | {f"{name}.json" for name in obj.get("runs", [])}
    return all(p.name in allowed for p in out.iterdir())


def write_bench(out: Path, runs: list[rundata.Run], manifest: dict) -> list[Path]:
    """Write the folder aside, then rename it into place (never a half-written DIR)."""
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not _is_bench_dir(out))):
        raise InputError("--out", "", f"{out} exists and is not an empty folder or a bench-data folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        for r in runs:
            rundata.save(tmp / f"{r.name}.json", r)
        write_json_atomic(tmp / MANIFEST, manifest)
        (tmp / README).write_text(
            f"{gelbench.SYNTHETIC_NOTE}.\nTrue parameters and settings: {MANIFEST}.\n"
            f"Fit with: needle-ompl fit {out} --method force --model double --out params.json\n")
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [out / f"{r.name}.json" for r in runs]


def _threshold_sd(given: float | None, truth: params.ForceParams) -> float:
    if given is not None:
        return given
    return truth.f_shear_log_sd if truth.f_shear_log_sd is not None else gelbench.BenchConfig().threshold_sd


def run(args: argparse.Namespace) -> int:
    truth = params.resolve(args.params, "--params")
    cfg = gelbench.BenchConfig(length=args.length, speed=args.speed, rate=args.rate,
                               kappa_sd=args.kappa_sd, force_noise=args.force_noise,
                               threshold_sd=_threshold_sd(args.threshold_sd, truth), label_sd=args.label_sd,
                               zigzag=args.zigzag)
    runs = gelbench.generate(truth, args.runs, args.seed, cfg)
    manifest = gelbench.manifest(truth, runs, args.seed, cfg)
    files = write_bench(Path(args.out), runs, manifest)
    sheared, at = manifest["sheared"], manifest["sheared_at"]
    jumps = sum(at[k] for k in gelbench.JUMPS)
    share = jumps / sheared if sheared else 0.0
    if args.json:
        print(json.dumps({"synthetic": True, "note": gelbench.SYNTHETIC_NOTE, "out": str(args.out),
                          "runs": len(runs), "sheared": sheared, "sheared_at": at,
                          "share_sheared_at_jump": share, "files": [str(f) for f in files],
                          "params": truth.to_dict(), "seed": args.seed}))
    else:
        print(f"wrote {len(runs)} SYNTHETIC runs (generated from known parameters, not measurements) "
              f"to {args.out}")
        print(f"{sheared} sheared within {cfg.length:g} mm, {jumps} of them ({100 * share:.0f} %) "
              f"at a jump of the peak f_perp ({at['segment join']} where a piece of the other rotation "
              f"state starts, {at['rotation switch']} at a rotation switch inside a duty-cycled piece); "
              f"truth and settings in {Path(args.out) / MANIFEST}")
    return 0
