"""`needle-ompl experiment spheres|scene|lung|report`: force vs length planner studies.

    experiment spheres --envs N --time T [--seed S] [--workers W | --scheduler ADDR] --out DIR [--resume]
    experiment scene SCENE.yaml --runs N --time T ...   (one scene, N seeds)
    experiment lung [--scene SCENE.yaml|chest-ct] --runs N --time T ...   (the shipped lung phantom)
    experiment report DIR

Each finished run is appended to DIR/results.jsonl at once; Ctrl-C or a kill loses no finished
run and ``--resume`` runs only what is missing. At the end (and with ``report``) DIR gets
``summary.json`` and the figures (``ratios.png/pdf``, ``example.png/pdf``).
"""

from __future__ import annotations

import argparse
import json
import os
from importlib.resources import files
from pathlib import Path

from ..errors import InputError
from .sphere_options import add_protocol_arguments, protocol_from_args


def _common(p: argparse.ArgumentParser, count: str) -> None:
    p.add_argument(count, type=int, required=True, help="number of scenes" if count == "--envs" else
                   "number of runs (seeds)")
    p.add_argument("--time", type=float, required=True, help="seconds per planner run")
    p.add_argument("--seed", type=int, default=0, help="seed of scene/run 0 (run i uses seed + i)")
    p.add_argument("--planner", default="rgrrt", help="inner planner (default rgrrt)")
    p.add_argument("--epsilon", type=float, default=1e-4)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--resume", action="store_true", help="continue the study in DIR")
    p.add_argument("--no-refine", dest="refine", action="store_false",
                   help="plan without refining solutions (the paper's planner)")
    p.add_argument("--risk", action="store_true",
                   help="a third arm: the risk objective (force plans ranked by executed CVaR90 under "
                   "the README's noise; its ranking time is not in --time)")


CHEST_CT = "chest-ct"
"""``experiment lung --scene chest-ct``: the shipped real-CT scene (scenes/chest_ct.py)."""


def _materialised_chest_ct(args: argparse.Namespace) -> str:
    """The shipped chest-CT scene, materialised in ``DIR/chest_ct`` with its segmentation (after
    the checks that would refuse the study, so a refused study writes nothing)."""
    from ..scenes.chest_ct import materialise
    from ..studies.experiments import Study, check_options, refuse_existing

    out = Path(args.out)
    check_options(Study("scene", args.runs, args.time, args.seed, args.planner, args.epsilon))
    refuse_existing(out, args.resume)
    return str(materialise(out / "chest_ct"))


def default_lung_scene() -> str:
    """The shipped lung phantom scene."""
    return str(files("needle_ompl.scenes") / "lung_phantom" / "scene.yaml")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", required=True, metavar="STUDY")
    sp = sub.add_parser("spheres", help="the paper's random sphere study")
    _common(sp, "--envs")
    add_protocol_arguments(sp)
    sc = sub.add_parser("scene", help="one scene file, many seeds")
    sc.add_argument("scene", metavar="SCENE.yaml")
    _common(sc, "--runs")
    lu = sub.add_parser("lung", help="the lung-biopsy study on the shipped phantom (or --scene)")
    lu.add_argument("--scene", default=None, metavar="SCENE.yaml",
                    help=f"scene file (default: the lung phantom); {CHEST_CT!r}: the shipped chest-CT scene, "
                    "its segmentation derived from slicerio's data into DIR/chest_ct/")
    _common(lu, "--runs")
    rp = sub.add_parser("report", help="rewrite summary.json and the figures from DIR's results")
    rp.add_argument("dir", metavar="DIR")


def run(args: argparse.Namespace) -> int:
    from ..studies.experiments import Study, run_study

    if args.study == "report":
        return _report(Path(args.dir))
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", "", f"must be >= 1, got {args.workers}")
    if args.study == "spheres":
        study = Study("spheres", args.envs, args.time, args.seed, args.planner, args.epsilon,
                      protocol=protocol_from_args(args).changes(), risk=args.risk, refine=args.refine)
    else:
        scene = args.scene if args.study == "scene" else (args.scene or default_lung_scene())
        if args.study == "lung" and args.scene == CHEST_CT:
            scene = _materialised_chest_ct(args)
        if not Path(scene).is_file():
            raise InputError(scene, "", "scene file not found")
        study = Study("scene", args.runs, args.time, args.seed, args.planner, args.epsilon,
                      str(Path(scene).resolve()), risk=args.risk, refine=args.refine)
    out = Path(args.out)
    records = run_study(study, out, resume=args.resume, workers=args.workers, scheduler=args.scheduler)
    return _report(out, study, records)


def _report(folder: Path, study=None, records=None) -> int:
    from ..studies.analysis import summarise
    from ..studies.experiments import load_study, study_scene
    from ..viz.study_figures import study_figures

    if study is None:
        study, records = load_study(folder)
    summary = summarise(records, study.envs, study.time)
    summary["study"] = study.to_dict()
    tmp = folder / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    os.replace(tmp, folder / "summary.json")

    figures = study_figures(summary, records, lambda index: study_scene(study, index), folder)
    fr, lr = summary["force_ratio"], summary["length_ratio"]
    line = (f"solved: force planner {summary['solved_force']}/{study.envs}, length planner "
            f"{summary['solved_length']}/{study.envs}; {summary['solved']} with a force ratio")
    if summary["zero_force"]:
        line += f" ({summary['zero_force']} straight force plans: no ratio)"
    if fr["count"]:
        line += (f"; force ratio {fr['mean']:.3g} +- {fr['std']:.2g} (median {fr['median']:.3g}, "
                 f"Q {fr['q25']:.3g}-{fr['q75']:.3g}); length ratio {lr['mean']:.5f} +- {lr['std']:.2g} "
                 f"(median {lr['median']:.5f}, Q {lr['q25']:.4f}-{lr['q75']:.4f})")
    print(line)
    print(f"summary {folder / 'summary.json'}; figures: {', '.join(str(f.name) for f in figures)}")
    return 0
