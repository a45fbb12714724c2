"""`needle-ompl scene <generator>`: write a scene file from a scene generator (its own, and
every generator a plugin registers: :mod:`.scene_plugins`)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import scene as scene_mod
from ..anatomy import markups_points
from ..errors import InputError
from ..validate import created_folder
from .sphere_options import add_protocol_arguments, protocol_from_args

RIB = re.compile(r"(^|[^a-z])ribs?([^a-z]|$)")
"""A structure name that names a rib (excluded from skin entry by default)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="generator", required=True, metavar="GENERATOR")
    rs = sub.add_parser("random-spheres", help="the paper's random sphere scene for a seed")
    rs.add_argument("--seed", type=int, required=True)
    rs.add_argument("--force-model", default="shear-double", help="preset name")
    rs.add_argument("--out", required=True, metavar="SCENE.yaml")
    add_protocol_arguments(rs)
    rs.set_defaults(make=_random_spheres)
    fs = sub.add_parser("from-segmentation", help="a scene from a segmentation: a label map (NIfTI, NRRD, "
                        "DICOM series), a 3D Slicer .seg.nrrd or a folder of NIfTI masks; RAS mm")
    fs.add_argument("image", metavar="SEG", help="label map (.nii, .nii.gz, .nrrd, .nhdr), Slicer "
                    "segmentation (.seg.nrrd), a folder of per-structure NIfTI masks or a DICOM folder")
    fs.add_argument("--obstacle-labels", required=True, metavar="NAME_OR_LABEL,...",
                    help="obstacle structures by name or label value (aorta,pulmonary_vein,7)")
    fs.add_argument("--tissue-labels", metavar="NAME:MU:F_C,...",
                    help="tissue per structure (mu, f_c); structures may be joined with + (lung+3:0.2:40)")
    fs.add_argument("--label-names", metavar="FILE",
                    help="names of a label map's labels: JSON {\"1\": \"artery\"}, a Slicer colour table "
                    "or an ITK-SNAP label description")
    fs.add_argument("--insertion", metavar="X,Y,Z|MARKUPS", help="insertion site: RAS mm, or a point in "
                    "a 3D Slicer markups file (FILE, FILE#LABEL or FILE#INDEX; .mrk.json or .fcsv, LPS or "
                    "RAS), which must lie in the image; required unless --points gives it or --entry "
                    "skin (then it is the mark --entry-within is measured from)")
    fs.add_argument("--entry", choices=("point", "skin"), default="point",
                    help="point (default): enter at --insertion; skin: anywhere on the body surface")
    fs.add_argument("--entry-structure", metavar="NAME",
                    help="--entry skin: the body is this structure (default: a structure named body, "
                    "else the union of all structures)")
    fs.add_argument("--ct", metavar="CT.nrrd|CT.nii.gz",
                    help="--entry skin: the body from this CT (HU threshold, largest component, holes "
                    "filled)")
    fs.add_argument("--body-threshold", type=float, metavar="HU",
                    help="--ct: body voxels are above this (default -300 HU)")
    fs.add_argument("--entry-max-angle", type=float, default=0.35, metavar="RAD",
                    help="--entry skin: largest angle between the needle and the inward skin normal "
                    "(default 0.35)")
    fs.add_argument("--entry-exclude", metavar="NAMES",
                    help="--entry skin: structures the needle must not cross under the skin, added to the "
                    "obstacles (default: every structure named rib or ribs, e.g. rib_left_1)")
    fs.add_argument("--entry-within", type=float, metavar="MM",
                    help="--entry skin: enter within MM of --insertion")
    fs.add_argument("--insertion-normal", metavar="DX,DY,DZ",
                    help="inward body-surface normal at the insertion site (with --max-angle)")
    fs.add_argument("--max-angle", type=float, metavar="RAD", help="largest angle to the normal")
    fs.add_argument("--patch-radius", type=float, default=0.0, metavar="MM",
                    help="enter anywhere on a disc of this radius around --insertion (a body-surface patch)")
    where = fs.add_mutually_exclusive_group(required=True)
    where.add_argument("--target", metavar="X,Y,Z|MARKUPS", help="target: RAS mm, or a markups point as for "
                       "--insertion")
    where.add_argument("--target-structure", metavar="NAME",
                       help="the target is the point deepest inside this structure")
    where.add_argument("--points", metavar="FILE.mrk.json|FILE.fcsv", help="insertion site and target from "
                       "one Slicer point list: the points labelled insertion (or entry) and target, or its "
                       "only two points in that order (instead of --insertion and --target)")
    fs.add_argument("--target-direction", metavar="DX,DY,DZ",
                    help="needle direction on arrival (default: free, any direction)")
    fs.add_argument("--target-max-angle", type=float, metavar="RAD",
                    help="with --target-direction: arrive within this angle of it (a cone)")
    fs.add_argument("--needle-from", metavar="SCENE.yaml", help="take needle and force model from this scene")
    fs.add_argument("--max-length", type=float, metavar="MM", help="longest insertion (default: needle's)")
    fs.add_argument("--representation", default="distance_field", choices=("distance_field", "mesh"))
    fs.add_argument("--out", required=True, metavar="SCENE.yaml")
    fs.set_defaults(make=_from_segmentation)
    lp = sub.add_parser("lung-phantom", help="the procedural lung phantom: label-map NIfTI + scene")
    lp.add_argument("--seed", type=int, required=True)
    lp.add_argument("--out", required=True, metavar="DIR", help="folder to write into (created if missing)")
    lp.set_defaults(emit=_lung_phantom)
    ve = sub.add_parser("vessels", help="lung vessels from a CT (HU threshold inside the lungs) added to a "
                        "Slicer segmentation as a new segment")
    ve.add_argument("ct", metavar="CT", help="the CT in HU (.nrrd, .nhdr, .nii, .nii.gz or a DICOM series "
                    "folder) on the segmentation's grid")
    ve.add_argument("--segmentation", required=True, metavar="SEG.seg.nrrd",
                    help="3D Slicer segmentation holding the lungs")
    ve.add_argument("--lungs", required=True, metavar="NAME_OR_LABEL,...",
                    help="the lung structures (\"right lung,left lung\"); each is eroded by one voxel")
    ve.add_argument("--threshold", type=float, default=None, metavar="HU",
                    help="vessel voxels are above this (default -400: between aerated lung, -900..-500, "
                    "and blood, +40)")
    ve.add_argument("--min-voxels", type=int, default=None, metavar="N",
                    help="drop 26-connected components with fewer voxels (default 3)")
    ve.add_argument("--name", default="vessels", help="name of the new segment (default vessels)")
    ve.add_argument("--out", required=True, metavar="OUT.seg.nrrd",
                    help="every input segment plus the vessels in a layer of their own")
    ve.set_defaults(emit=_vessels)
    cc = sub.add_parser("chest-ct", help="the lung-biopsy scene on slicerio's chest CT: "
                        "DIR/chest_ct.seg.nrrd (with derived vessels) + DIR/lung_biopsy.yaml")
    cc.add_argument("--out", required=True, metavar="DIR", help="folder to write into (created if missing)")
    cc.set_defaults(emit=_chest_ct)
    from .scene_plugins import add_plugin_generators

    add_plugin_generators(sub, set(sub.choices))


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


def _point(flag: str, text: str) -> tuple[np.ndarray, str | None]:
    """``X,Y,Z`` in RAS mm, else a markups reference (anything that is not a list of numbers):
    (the point, the reference it was read from or None)."""
    try:
        [float(v) for v in text.split(",")]
    except ValueError:
        return _markups(flag, markups_points.resolve, text), text
    return np.array(_numbers(flag, text, 3)), None


def _markups(flag: str, read: Callable[[str], Any], text: str) -> Any:
    """``read(text)`` with its InputError prefixed by ``flag`` (the message names the file)."""
    try:
        return read(text)
    except InputError as exc:
        raise InputError(flag, "", str(exc)) from None


def _insertion_required(args: argparse.Namespace) -> bool:
    """--insertion must be given unless another flag places the insertion site (or the needle
    may enter anywhere on the skin)."""
    return args.points is None and args.entry != "skin"


def _endpoints(args: argparse.Namespace) -> tuple[tuple[np.ndarray, str | None] | None,
                                                  tuple[np.ndarray, str | None] | None]:
    """(insertion, target) from --points, or from --insertion and --target, each as (RAS point, the
    markups reference it came from or None); None where no flag gives it (--target-structure)."""
    if args.points is not None:
        if args.insertion is not None:
            raise InputError("--points", "", "gives the insertion site too: drop --insertion")
        insertion, target = _markups("--points", markups_points.insertion_and_target, args.points)
        return (insertion, args.points), (target, args.points)
    if args.insertion is None and _insertion_required(args):
        raise InputError("--insertion", "", "required (or --points FILE holding insertion and target, "
                         "or --entry skin)")
    return (None if args.insertion is None else _point("--insertion", args.insertion),
            None if args.target is None else _point("--target", args.target))


def _inside(flag: str, given: tuple[np.ndarray, str | None] | None, low: np.ndarray,
            high: np.ndarray) -> None:
    """A point read from a markups file must lie in the segmentation image's box."""
    if given is None or given[1] is None:
        return
    point, reference = given
    if np.any(point < low) or np.any(point > high):
        box = ", ".join(f"{a} {lo:.1f}..{hi:.1f}" for a, lo, hi in zip("xyz", low, high, strict=True))
        where = ", ".join(f"{v:.1f}" for v in point)
        raise InputError(flag, reference, f"point ({where}) RAS mm lies outside the segmentation image "
                         f"({box}); is the file for this image?")


def _names(flag: str, text: str, sep: str = ",") -> list[str | int]:
    """Structure names or label values (a bare integer is a label value)."""
    out: list[str | int] = []
    for item in text.split(sep):
        item = item.strip()
        if not item:
            raise InputError(flag, "", f"empty structure name in {text!r}")
        out.append(int(item) if item.isdigit() else item)
    return out


def _tissue(text: str) -> list[dict[str, Any]]:
    out = []
    for item in text.split(","):
        parts = item.rsplit(":", 2)
        if len(parts) != 3:
            raise InputError("--tissue-labels", "", f"expected NAME:MU:F_C, got {item!r}")
        mu, f_c = _numbers("--tissue-labels", f"{parts[1]},{parts[2]}", 2)
        out.append({"labels": _names("--tissue-labels", parts[0], "+"), "mu": mu, "f_c": f_c})
    return out


def _from_segmentation(args: argparse.Namespace) -> scene_mod.Scene:
    from ..anatomy.catalogue import open_segmentation
    from ..anatomy.deepest import deepest_point
    from ..anatomy.field_cache import FieldCache

    out = Path(args.out)
    image = Path(args.image)
    names = Path(args.label_names) if args.label_names else None
    if names is not None and not names.is_file():
        raise InputError("--label-names", "", f"no such file {names}")
    given_insertion, given_target = _endpoints(args)
    seg = open_segmentation(image, names, FieldCache(out.parent))
    obstacles = _names("--obstacle-labels", args.obstacle_labels)
    seg.find(obstacles, "--obstacle-labels", "")
    skin = args.entry == "skin"
    insertion = None if given_insertion is None else given_insertion[0]
    if args.target_structure is not None:
        (structure,) = seg.find([args.target_structure], "--target-structure", "")
        target, _ = deepest_point(seg, structure, "--target-structure")
    else:
        target = given_target[0]
    direction = None if args.target_direction is None else _numbers("--target-direction",
                                                                     args.target_direction, 3)
    if args.target_max_angle is not None:
        if direction is None:
            raise InputError("--target-max-angle", "", "needs --target-direction (the cone's axis)")
        if not 0.0 < args.target_max_angle <= np.pi:
            raise InputError("--target-max-angle", "", f"must lie in (0, pi], got {args.target_max_angle}")
    low, high = seg.bounds()
    _inside("--points" if args.points else "--insertion", given_insertion, low, high)
    _inside("--points" if args.points else "--target", given_target, low, high)
    entry: dict[str, Any] = {"type": "segmentation",
                             "image": os.path.relpath(image.resolve(), out.parent.resolve()),
                             "labels": obstacles}
    if names is not None:
        entry["label_names"] = os.path.relpath(names.resolve(), out.parent.resolve())
    entry["representation"] = args.representation
    obj: dict[str, Any] = {
        "format": scene_mod.SCENE_FORMAT, "version": 1, "name": out.stem,
        "target": {"position": target.tolist(), **({} if direction is None else {"direction": direction})},
        "obstacles": [entry],
    }
    if args.target_max_angle is not None:
        obj["target"]["max_angle"] = args.target_max_angle
    if skin:
        obj["insertion"] = _skin_insertion(args, seg, image, insertion, out)
        entry["labels"] = obstacles + [n for n in _excluded(args, seg) if n not in obstacles]
    else:
        obj["insertion"] = {"position": insertion.tolist(), "tolerance": 0.5}
        obj["bounds"] = {"low": [min(v) - 5.0 for v in zip(low, insertion, target, strict=True)],
                         "high": [max(v) + 5.0 for v in zip(high, insertion, target, strict=True)]}
    if not skin and (args.insertion_normal is not None or args.max_angle is not None or args.patch_radius):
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
    if args.max_length is not None:
        if not args.max_length > 0:
            raise InputError("--max-length", "", f"must be > 0, got {args.max_length}")
        obj["needle"] = {**obj.get("needle", {}), "max_length": args.max_length}
    return scene_mod.from_dict(obj, str(out), out.parent)


def _skin_insertion(args: argparse.Namespace, seg, image: Path, mark: np.ndarray | None, out: Path
                    ) -> dict[str, Any]:
    """The scene's ``insertion`` for ``--entry skin`` (:mod:`needle_ompl.regions.skin`)."""
    if args.insertion_normal is not None or args.patch_radius:
        raise InputError("--entry", "", "skin entry takes the normal from the skin: no --insertion-normal "
                         "or --patch-radius")
    if not 0.0 < args.entry_max_angle < np.pi / 2:
        raise InputError("--entry-max-angle", "", f"must lie in (0, pi/2), got {args.entry_max_angle}")
    if args.ct is not None:
        ct = Path(args.ct)
        if not ct.exists():
            raise InputError("--ct", "", f"no such file {ct}")
        body: dict[str, Any] = {"ct": os.path.relpath(ct.resolve(), out.parent.resolve())}
        if args.body_threshold is not None:
            body["threshold"] = args.body_threshold
    else:
        body = {"image": os.path.relpath(image.resolve(), out.parent.resolve())}
        name = args.entry_structure
        if name is None and any(s.name.lower() == "body" for s in seg.structures):
            name = "body"
        if name is None:
            body["structures"] = "all"
        else:
            (structure,) = seg.find([name], "--entry-structure", "")
            body["structure"] = structure.name
    ins: dict[str, Any] = {"region": "skin", "tolerance": 0.5, "max_angle": args.entry_max_angle,
                           "body": body}
    if args.entry_within is not None:
        if mark is None:
            raise InputError("--entry-within", "", "needs the mark as --insertion X,Y,Z")
        if not args.entry_within > 0:
            raise InputError("--entry-within", "", f"must be > 0, got {args.entry_within}")
        ins["within"] = {"point": mark.tolist(), "radius": args.entry_within}
    return ins


def _excluded(args: argparse.Namespace, seg) -> list[str | int]:
    """``--entry-exclude`` structures, by default every structure named rib or ribs as a word
    (``ribs``, ``rib_left_1``, ``Rib 3``)."""
    if args.entry_exclude is not None:
        names = _names("--entry-exclude", args.entry_exclude)
        return [s.name for s in seg.find(names, "--entry-exclude", "")]
    return [s.name for s in seg.structures if RIB.search(s.name.lower())]


def _lung_phantom(args: argparse.Namespace) -> int:
    from ..scenes.lung_phantom import write_phantom

    if args.seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {args.seed}")
    out = Path(args.out)
    with created_folder(out, "--out"):
        path = write_phantom(args.seed, out)
    print(f"wrote {path} and {path.parent / 'lung_phantom.nii.gz'}")
    return 0


def _vessels(args: argparse.Namespace) -> int:
    from ..anatomy.vessels import DEFAULT_MIN_VOXELS, DEFAULT_THRESHOLD, add_vessels

    threshold = DEFAULT_THRESHOLD if args.threshold is None else args.threshold
    min_voxels = DEFAULT_MIN_VOXELS if args.min_voxels is None else args.min_voxels
    if not args.name.strip():
        raise InputError("--name", "", "must not be empty")
    result = add_vessels(args.ct, args.segmentation, _names("--lungs", args.lungs), args.out,
                         threshold, min_voxels, args.name.strip())
    print(f"wrote {result.path}: {args.name.strip()!r} ({result.voxels} voxels in {result.components} "
          f"components, HU > {threshold:g}, >= {min_voxels} voxels) in layer {result.layer}")
    return 0


def _chest_ct(args: argparse.Namespace) -> int:
    from ..scenes.chest_ct import SEG_NAME, write_chest_ct

    out = Path(args.out)
    with created_folder(out, "--out"):
        path = write_chest_ct(out)
    print(f"wrote {path} and {out / SEG_NAME}")
    return 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "emit", None) is not None:
        return args.emit(args)
    out = Path(args.out)
    with created_folder(out.parent, "--out"):
        scene = args.make(args)
        scene_mod.save(out, scene)
    print(f"wrote {out}: {scene.name}, {len(scene.obstacles)} obstacles")
    return 0
