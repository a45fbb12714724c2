"""`needle-ompl force PATH.json`: forces along a given needle path."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import force, params
from ..errors import InputError
from ..path import NeedlePath


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="path or plan JSON (segments base -> tip)")
    parser.add_argument("--params", default=None,
                        help="preset (" + ", ".join(params.PRESETS) + ") or parameter JSON; "
                        "default: the plan's own force model, else " + params.DEFAULT_PRESET)
    parser.add_argument("--shear-force", type=float, default=None, metavar="F",
                        help="average shearing force f_shear (mN/mm); default: the model's")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--profile", metavar="OUT.csv", help="write s, n, f_perp per sample")
    parser.add_argument("--spacing", type=float, default=0.5, help="profile spacing (mm)")


def evaluate(path: NeedlePath, model: params.ForceParams, f_shear: float | None) -> dict[str, Any]:
    """Everything the command reports, in file units."""
    peak = force.bottleneck(path.curvature, path.length, model, path.tissue)
    frames = path.frames()
    position = frames[peak.segment][0]
    depth = None if f_shear is None else force.shear_depth(path.curvature, path.length, model, f_shear,
                                                                  path.tissue)
    return {
        "cost": peak.cost,
        "insertion_force": force.insertion_force(path.curvature, path.length, model, path.tissue),
        "shear_force": f_shear,
        "shear_depth": depth,
        "peak": {"s": peak.s, "position": position.tolist(), "depth": peak.depth,
                 "segment": peak.segment, "track": peak.track},
        "length": path.total_length,
        "model": model.to_dict(),
    }


def _model_for(args: argparse.Namespace, raw: dict[str, Any]) -> params.ForceParams:
    if args.params is not None:
        return params.resolve(args.params, "--params")
    embedded = raw.get("force_model") if isinstance(raw, dict) else None
    if embedded is not None:
        return params.resolve(embedded, f"{args.path}: force_model")
    return params.PRESETS[params.DEFAULT_PRESET]


def run(args: argparse.Namespace) -> int:
    from ..path import from_dict, read_json

    raw = read_json(args.path)
    model = _model_for(args, raw)
    path = from_dict(raw, args.path, kappa_max=model.kappa_max)
    f_shear = model.f_shear if args.shear_force is None else args.shear_force
    if f_shear is not None and not (math.isfinite(f_shear) and f_shear > 0):
        raise InputError("--shear-force", "", f"must be a positive finite number, got {f_shear}")
    if not (math.isfinite(args.spacing) and args.spacing > 0):
        raise InputError("--spacing", "", f"must be positive, got {args.spacing}")
    result = evaluate(path, model, f_shear)
    if args.profile:
        prof = force.profile(path.curvature, path.length, model, spacing=args.spacing, tissue=path.tissue)
        _write_profile(Path(args.profile), prof)
    if args.json:
        print(json.dumps(result))
    else:
        _print_text(result)
    return 0


def _write_profile(out: Path, prof: force.Profile) -> None:
    tmp = out.with_name(f".{out.name}.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["s", "n", "f_perp"])
        for row in np.column_stack([prof.s, prof.n, prof.f_perp]):
            w.writerow([f"{v:.10g}" for v in row])
    tmp.replace(out)


def _print_text(r: dict[str, Any]) -> None:
    depth = "never" if r["shear_depth"] is None else f"{r['shear_depth']:.3f} mm"
    shear = "" if r["shear_force"] is None else f" (f_shear {r['shear_force']:g} mN/mm)"
    x, y, z = r["peak"]["position"]
    print(f"bottleneck cost   {r['cost']:.6g} mN/mm")
    print(f"insertion force   {r['insertion_force']:.6g} mN")
    print(f"shearing depth    {depth}{shear}")
    print(f"peak f_perp at    s = {r['peak']['s']:.3f} mm, ({x:.3f}, {y:.3f}, {z:.3f}) mm, "
          f"tip depth {r['peak']['depth']:.3f} mm, {r['peak']['track']} set")
    print(f"path length       {r['length']:.3f} mm")
