"""`needle-ompl scene <generator>`: write a scene file from a scene plugin."""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any

from .. import scene as scene_mod
from ..errors import InputError
from .sphere_options import add_protocol_arguments, protocol_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="generator", required=True, metavar="GENERATOR")
    rs = sub.add_parser("random-spheres", help="the paper's random sphere scene for a seed")
    rs.add_argument("--seed", type=int, required=True)
    rs.add_argument("--force-model", default="shear-double", help="preset name")
    rs.add_argument("--out", required=True, metavar="SCENE.yaml")
    add_protocol_arguments(rs)
    rs.set_defaults(make=_random_spheres)
    fs = sub.add_parser("from-segmentation", help="a scene from a label-map image (NIfTI, NRRD or a DICOM "
                        "series); coordinates in the image's world frame (RAS mm)")
    fs.add_argument("image", help="label map (.nii, .nii.gz, .nrrd, .nhdr) or a DICOM series folder")
    fs.add_argument("--obstacle-labels", required=True, metavar="L,L,...")
    fs.add_argument("--tissue-labels", metavar="L:MU:F_C,...",
                    help="tissue per label (mu, f_c); labels may be joined with + (3+4:0.2:40)")
    fs.add_argument("--insertion", required=True, metavar="X,Y,Z")
    fs.add_argument("--insertion-normal", metavar="DX,DY,DZ",
                    help="inward body-surface normal at the insertion site (with --max-angle)")
    fs.add_argument("--max-angle", type=float, metavar="RAD", help="largest angle to the normal")
    fs.add_argument("--patch-radius", type=float, default=0.0, metavar="MM",
                    help="enter anywhere on a disc of this radius around --insertion (a body-surface patch)")
    fs.add_argument("--target", required=True, metavar="X,Y,Z")
    fs.add_argument("--target-direction", required=True, metavar="DX,DY,DZ")
    fs.add_argument("--needle-from", metavar="SCENE.yaml", help="take needle and force model from this scene")
    fs.add_argument("--representation", default="distance_field", choices=("distance_field", "mesh"))
    fs.add_argument("--out", required=True, metavar="SCENE.yaml")
    fs.set_defaults(make=_from_segmentation)
    lp = sub.add_parser("lung-phantom", help="the procedural lung phantom: label-map NIfTI + scene")
    lp.add_argument("--seed", type=int, required=True)
    lp.add_argument("--out", required=True, metavar="DIR")
    lp.set_defaults(emit=_lung_phantom)


def _random_spheres(args: argparse.Namespace) -> scene_mod.Scene:
    from ..params import PRESETS
    from ..scenes.random_spheres import random_spheres_scene

    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    if args.force_model not in PRESETS:
        raise InputError("--force-model", "", f"unknown preset {args.force_model!r}")
    return random_spheres_scene(args.seed, force_model=args.force_model, protocol=protocol_from_args(args))


def _numbers(flag: str, text: str, size: int | None = None) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(flag, "", f"expected comma-separated numbers, got {text!r}") from None
    if size is not None and len(values) != size:
        raise InputError(flag, "", f"expected {size} numbers, got {text!r}")
    return values


def _labels(flag: str, text: str, sep: str = ",") -> list[int]:
    try:
        return [int(v) for v in text.split(sep)]
    except ValueError:
        raise InputError(flag, "", f"expected integer labels, got {text!r}") from None


def _tissue(text: str) -> list[dict[str, Any]]:
    out = []
    for item in text.split(","):
        parts = item.split(":")
        if len(parts) != 3:
            raise InputError("--tissue-labels", "", f"expected LABEL:MU:F_C, got {item!r}")
        mu, f_c = _numbers("--tissue-labels", f"{parts[1]},{parts[2]}", 2)
        out.append({"labels": _labels("--tissue-labels", parts[0], "+"), "mu": mu, "f_c": f_c})
    return out


def _from_segmentation(args: argparse.Namespace) -> scene_mod.Scene:
    from ..scenes.segmentation import read_label_map

    out = Path(args.out)
    image = Path(args.image)
    low, high = read_label_map(image).bounds()
    insertion = _numbers("--insertion", args.insertion, 3)
    target = _numbers("--target", args.target, 3)
    obj: dict[str, Any] = {
        "format": scene_mod.SCENE_FORMAT, "version": 1, "name": out.stem,
        "insertion": {"position": insertion, "tolerance": 0.5},
        "target": {"position": target, "direction": _numbers("--target-direction", args.target_direction, 3)},
        "obstacles": [{"type": "segmentation",
                       "image": os.path.relpath(image.resolve(), out.parent.resolve()),
                       "labels": _labels("--obstacle-labels", args.obstacle_labels),
                       "representation": args.representation}],
        "bounds": {"low": [min(v) - 5.0 for v in zip(low, insertion, target, strict=True)],
                   "high": [max(v) + 5.0 for v in zip(high, insertion, target, strict=True)]},
    }
    if args.insertion_normal is not None or args.max_angle is not None or args.patch_radius:
        if args.insertion_normal is None or args.max_angle is None:
            raise InputError("--insertion-normal", "", "--insertion-normal and --max-angle go together "
                             "(and --patch-radius needs both)")
        obj["insertion"].update(direction=_numbers("--insertion-normal", args.insertion_normal, 3),
                                max_angle=args.max_angle)
        if args.patch_radius:
            obj["insertion"]["radius"] = args.patch_radius
    if args.tissue_labels:
        obj["tissue"] = _tissue(args.tissue_labels)
    if args.needle_from:
        donor = scene_mod.load(args.needle_from)
        obj["needle"] = dataclasses.asdict(donor.needle)
        obj["force_model"] = donor.force_model.to_dict()
    return scene_mod.from_dict(obj, str(out), out.parent)


def _lung_phantom(args: argparse.Namespace) -> int:
    from ..scenes.lung_phantom import write_phantom

    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    out = Path(args.out)
    if not out.is_dir():
        raise InputError("--out", "", f"directory {out} does not exist")
    path = write_phantom(args.seed, out)
    print(f"wrote {path} and {path.parent / 'lung_phantom.nii.gz'}")
    return 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "emit", None) is not None:
        return args.emit(args)
    out = Path(args.out)
    if not out.parent.exists():
        raise InputError("--out", "", f"directory {out.parent} does not exist")
    scene = args.make(args)
    scene_mod.save(out, scene)
    print(f"wrote {out}: {scene.name}, {len(scene.obstacles)} obstacles")
    return 0
