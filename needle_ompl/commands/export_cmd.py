"""`needle-ompl export PLAN.json [PLAN.json ...] --slicer OUT.mrk.json [--slicer-model OUT.vtk|OUT.stl]`.

Sends solved plans back into 3D Slicer (see :mod:`needle_ompl.export`):

- ``--slicer``: a Markups JSON file (schema v1.0.3) with the centreline as a Curve carrying
  f_perp (mN/mm) per control point, and the insertion and target points as a Fiducial list.
  Several plans (of one target) go into one file: a Curve per plan named after its file stem,
  each with its own f_perp, and one Fiducial list with every insertion point (``insertion``,
  ``insertion 2``, ...) and the shared ``target`` once;
- ``--slicer-model``: the needle as a closed tube surface (radius = needle diameter / 2),
  legacy VTK (with a point scalar ``f_perp``) or ASCII STL; one plan only (with several plans
  it is refused: export each needle on its own);

both in ``--coordinate-system`` RAS (default: the project's world frame, NIfTI convention) or
LPS (x and y negated), stated in the file. Every input and output name is checked before
anything is written, and each file is written atomically (its folder created when missing): on
any error nothing is written.
"""

from __future__ import annotations

import argparse

from ..errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", metavar="PLAN.json", nargs="+",
                        help="solved plan file(s) (needle-ompl plan --out); several must share the target")
    parser.add_argument("--slicer", metavar="OUT.mrk.json",
                        help="write a Slicer Markups JSON file: centreline Curve with f_perp per "
                        "control point (one per plan, named after its file), insertion and target points")
    parser.add_argument("--slicer-model", metavar="OUT.vtk|OUT.stl",
                        help="write the needle as a closed tube surface model (legacy VTK or STL); "
                        "one plan only")
    parser.add_argument("--coordinate-system", default="RAS", metavar="RAS|LPS",
                        help="coordinate system of the files (default RAS, the plan's world frame; "
                        "LPS negates x and y)")


def run(args: argparse.Namespace) -> int:
    from ..export import centreline, files, frames, slicer_markups, slicer_model

    system = frames.coordinate_system(args.coordinate_system)
    if not args.slicer and not args.slicer_model:
        raise InputError("--slicer", "", "give --slicer OUT.mrk.json, --slicer-model OUT.vtk|OUT.stl, "
                         "or both")
    if args.slicer_model and len(args.plan) > 1:
        raise InputError("--slicer-model", "", f"writes one needle: give one PLAN.json, not {len(args.plan)} "
                         "(export the models one by one)")
    markups_out = (None if not args.slicer
                   else files.output_path(args.slicer, "--slicer", (".mrk.json",), *args.plan))
    model_out = (None if not args.slicer_model
                 else files.output_path(args.slicer_model, "--slicer-model", slicer_model.SUFFIXES,
                                        *args.plan))
    plans = [centreline.read(p) for p in args.plan]
    outputs = []
    if markups_out is not None:
        outputs.append((markups_out, slicer_markups.dumps_of(plans, system)))
    if model_out is not None:
        outputs.append((model_out, slicer_model.model_text(plans[0], system, model_out.suffix)))
    files.write_all(outputs)
    points = sum(len(plan.points) for plan in plans)
    lengths = ", ".join(f"{plan.length:.2f}" for plan in plans)
    peak = max(float(plan.f_perp.max()) for plan in plans)
    what = "" if len(plans) == 1 else f"{len(plans)} plans, "
    for path, _ in outputs:
        print(f"wrote {path} ({system}, {what}{points} centreline points, "
              f"L = {lengths} mm, largest f_perp of the final shape {peak:.4g} mN/mm)")
    return 0
