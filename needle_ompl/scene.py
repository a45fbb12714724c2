"""Scene and Needle: workspace, insertion site, target pose, obstacles, force model; YAML files.

Scene file (YAML or JSON; ``format: needle-ompl/scene``, version 1, both optional)::

    needle:    {kappa_max: 0.02, diameter: 1.0, clearance: 1.0, max_length: 200.0}
    insertion: {position: [x, y, z], tolerance: 0.5,          # tolerance optional (mm)
                direction: [dx, dy, dz], max_angle: 0.5,       # optional cone (rad)
                radius: 15.0}                # optional: a patch (disc) of the body surface
    target:    {position: [x, y, z], direction: [dx, dy, dz]}  # the needle's direction on arrival;
                                                  # omitted: any direction (a free target pose);
                                                  # max_angle: any within that angle of it
    obstacles: [{type: sphere, center: [x, y, z], radius: r}, ...]   # or type: segmentation
    tissue:    [{labels: [lung], mu: 0.2, f_c: 40.0}, ...]     # optional, needs a segmentation
    force_model: shear-double          # a preset name, a parameter file, or the parameter object
    bounds:    {low: [x, y, z], high: [x, y, z]}                # optional

Units mm. A scene is checked when read: unknown keys or obstacle types, a target or insertion
site inside or closer than diameter/2 + clearance to an obstacle, a zero target direction,
kappa_max <= 0, points outside the bounds, or a target farther than max_length all raise
:class:`~needle_ompl.errors.InputError` naming the field.

A ``position`` of the insertion site or the target may also be a string naming a point in a
3D Slicer markups file, resolved relative to the scene file's folder: ``"nodule.mrk.json#tumour"``
(``FILE``, ``FILE#LABEL`` or ``FILE#INDEX``; LPS files are converted to RAS, see
:mod:`needle_ompl.anatomy.markups_points`). Saving a scene writes the resolved numbers.

An insertion ``radius`` > 0 makes the insertion site a patch of the body surface: the disc of
that radius around ``position`` normal to ``direction`` (pointing into the body), entered at an
angle of at most ``max_angle`` to it (see :mod:`needle_ompl.regions.insertion`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import params as params_mod
from .anatomy import markups_points
from .anatomy.body_field import open_body
from .anatomy.crop import Reach
from .anatomy.tissue import check_tissue  # importing it also registers ``type: segmentation``
from .errors import InputError
from .params import ForceParams
from .regions.skin import SkinRegion, build_region, parse_spec
from .validate import mapping, no_unknown_keys, number, read_text, require, vector
from .world.collision import SAFETY_MARGIN
from .world.obstacles import Obstacle, parse_obstacle

SCENE_FORMAT = "needle-ompl/scene"
REACH_SLACK = 1.0
"""mm added to the tube radius around the box a plan can occupy (:class:`Reach`)."""


@dataclass(frozen=True)
class Needle:
    """kappa_max (1/mm), outer diameter and clearance (mm), maximum insertion length (mm)."""

    kappa_max: float = 0.02
    diameter: float = 1.0
    clearance: float = 1.0
    max_length: float = 250.0

    @property
    def tube_radius(self) -> float:
        """The swept radius every obstacle must stay outside: diameter/2 + clearance."""
        return self.diameter / 2.0 + self.clearance


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated planning problem in world millimetres."""

    needle: Needle
    insertion: np.ndarray
    target: np.ndarray
    target_direction: np.ndarray | None
    """Unit direction of the needle on arrival, or None when it may arrive from any direction."""
    obstacles: tuple[Obstacle, ...]
    force_model: ForceParams
    bounds_low: np.ndarray
    bounds_high: np.ndarray
    insertion_tolerance: float = 0.5
    insertion_direction: np.ndarray | None = None
    insertion_max_angle: float | None = None
    name: str = "scene"
    source: str = "scene"
    extra: dict[str, Any] = field(default_factory=dict)
    insertion_radius: float = 0.0
    skin: SkinRegion | None = None
    target_max_angle: float | None = None
    """With ``target_direction``: the needle may arrive within this angle (rad) of it (a cone)."""
    """Entry anywhere on the admissible skin (:mod:`needle_ompl.regions.skin`); ``insertion`` is then
    its reference point."""

    def to_dict(self) -> dict[str, Any]:
        """The scene-file form (round-trips through :func:`from_dict`)."""
        ins: dict[str, Any] = {"position": self.insertion.tolist(), "tolerance": self.insertion_tolerance}
        if self.skin is not None:
            ins.update(self.skin.spec.to_dict())
        if self.insertion_direction is not None:
            ins["direction"] = self.insertion_direction.tolist()
            ins["max_angle"] = self.insertion_max_angle
        if self.insertion_radius > 0:
            ins["radius"] = self.insertion_radius
        return {
            "format": SCENE_FORMAT,
            "version": 1,
            "name": self.name,
            "needle": dataclasses.asdict(self.needle),
            "insertion": ins,
            "target": {"position": self.target.tolist()} if self.target_direction is None else
                      {"position": self.target.tolist(), "direction": self.target_direction.tolist(),
                       **({} if self.target_max_angle is None else {"max_angle": self.target_max_angle})},
            "obstacles": [o.to_dict() for o in self.obstacles],
            "force_model": self.force_model.to_dict(),
            "bounds": {"low": self.bounds_low.tolist(), "high": self.bounds_high.tolist()},
            **self.extra,
        }


_TOP = {"format", "version", "name", "needle", "insertion", "target", "obstacles", "force_model",
        "bounds", "description", "tissue"}


def default_bounds(insertion: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box around insertion site and target with a margin of max(20 mm, half their distance)."""
    margin = max(20.0, 0.5 * float(np.linalg.norm(target - insertion)))
    return np.minimum(insertion, target) - margin, np.maximum(insertion, target) + margin


def from_dict(obj: Any, source: str = "scene", base_dir: Path | None = None) -> Scene:
    """Parse and check a scene object; every problem names ``source`` and the field."""
    obj = mapping(source, "", obj)
    no_unknown_keys(source, obj, _TOP)
    fmt = obj.get("format", SCENE_FORMAT)
    if fmt != SCENE_FORMAT:
        raise InputError(source, "format", f"expected {SCENE_FORMAT!r}, got {fmt!r}")
    if obj.get("version", 1) != 1:
        raise InputError(source, "version", f"unsupported version {obj.get('version')!r}")
    needle = _needle(source, obj.get("needle", {}))
    ins = mapping(source, "insertion", require(source, obj, "insertion"))
    skin_spec = None
    if ins.get("region") is not None:
        if ins["region"] != "skin":
            raise InputError(source, "insertion.region", f"must be 'skin', got {ins['region']!r}")
        skin_spec = parse_spec(source, ins, base_dir)
        ins = {k: v for k, v in ins.items() if k in ("position", "tolerance")}
    no_unknown_keys(source, ins, {"position", "tolerance", "direction", "max_angle", "radius"}, "insertion.")
    insertion = (None if skin_spec is not None and "position" not in ins
                 else _position(source, "insertion.position", require(source, ins, "position", "insertion."),
                                base_dir))
    tol = number(source, "insertion.tolerance", ins.get("tolerance", 0.5), minimum=0.0)
    ins_dir, ins_angle = None, None
    if "direction" in ins or "max_angle" in ins:
        d = vector(source, "insertion.direction", require(source, ins, "direction", "insertion."),
                   nonzero=True)
        ins_dir = d / np.linalg.norm(d)
        ins_angle = number(source, "insertion.max_angle", require(source, ins, "max_angle", "insertion."),
                           minimum=0.0, strict=True, maximum=np.pi)
    patch = number(source, "insertion.radius", ins.get("radius", 0.0), minimum=0.0)
    if patch > 0 and ins_dir is None:
        raise InputError(source, "insertion.radius",
                         "a patch needs the surface normal as insertion.direction and insertion.max_angle")
    if patch > 0 and ins_angle >= np.pi / 2:
        raise InputError(source, "insertion.max_angle", "must be below pi/2 for a patch")
    tgt = mapping(source, "target", require(source, obj, "target"))
    no_unknown_keys(source, tgt, {"position", "direction", "max_angle"}, "target.")
    target = _position(source, "target.position", require(source, tgt, "position", "target."), base_dir)
    direction = None
    if tgt.get("direction") is not None:
        direction = vector(source, "target.direction", tgt["direction"], nonzero=True)
        direction = direction / np.linalg.norm(direction)
    target_angle = None
    if tgt.get("max_angle") is not None:
        if direction is None:
            raise InputError(source, "target.max_angle", "needs target.direction (the cone's axis)")
        target_angle = number(source, "target.max_angle", tgt["max_angle"], minimum=0.0, strict=True,
                              maximum=np.pi)
    raw_obs = obj.get("obstacles", [])
    if raw_obs is None:
        raw_obs = []
    if not isinstance(raw_obs, list):
        raise InputError(source, "obstacles", "expected a list")
    obstacles = tuple(parse_obstacle(source, f"obstacles[{i}]", o, base_dir)
                      for i, o in enumerate(raw_obs))
    model = _force_model(source, obj.get("force_model", params_mod.DEFAULT_PRESET), needle, base_dir)
    body = (None if skin_spec is None
            else open_body(skin_spec.body, source, obstacles, target, needle.max_length, base_dir))
    if "bounds" in obj:
        b = mapping(source, "bounds", obj["bounds"])
        no_unknown_keys(source, b, {"low", "high"}, "bounds.")
        low = vector(source, "bounds.low", require(source, b, "low", "bounds."))
        high = vector(source, "bounds.high", require(source, b, "high", "bounds."))
        if np.any(high <= low):
            raise InputError(source, "bounds", "high must exceed low on every axis")
    elif body is not None:
        low, high = body.low, body.high
    else:
        low, high = default_bounds(insertion, target)
    if body is None:
        reach = Reach(target, insertion, max(patch, tol), needle.max_length, low, high,
                      needle.tube_radius + SAFETY_MARGIN + REACH_SLACK)
    else:  # the base may be anywhere within max_length of the target
        reach = Reach(target, target, needle.max_length, needle.max_length, low, high,
                      needle.tube_radius + SAFETY_MARGIN + REACH_SLACK)
    for ob in obstacles:
        ob.bind_reach(reach)
    skin = None
    if body is not None:
        def keep_clear(points: np.ndarray) -> np.ndarray:
            ok = np.all((points >= low) & (points <= high), axis=1)
            for ob in obstacles:
                ok &= ob.keeps_clear(points, needle.tube_radius)
            return ok

        skin = build_region(skin_spec, body, source, target, needle.max_length, tol, keep_clear, insertion)
        insertion = skin.center
    extra = {"tissue": check_tissue(source, obj["tissue"], obstacles)} if "tissue" in obj else {}
    scene = Scene(needle, insertion, target, direction, obstacles, model,
                  low, high, tol, ins_dir, ins_angle, str(obj.get("name", Path(source).stem)), source,
                  extra, patch, skin, target_angle)
    check_feasible(scene)
    return scene


def _position(source: str, field: str, raw: Any, base_dir: Path | None) -> np.ndarray:
    """[x, y, z], or a markups reference (a string) resolved relative to ``base_dir``."""
    if isinstance(raw, str):
        try:
            return markups_points.resolve(raw, base_dir)
        except InputError as exc:
            raise InputError(source, field, str(exc)) from None
    return vector(source, field, raw)


def _needle(source: str, raw: Any) -> Needle:
    raw = mapping(source, "needle", raw)
    no_unknown_keys(source, raw, {"kappa_max", "diameter", "clearance", "max_length"}, "needle.")
    d = Needle()
    return Needle(
        kappa_max=number(source, "needle.kappa_max", raw.get("kappa_max", d.kappa_max), minimum=0.0,
                         strict=True),
        diameter=number(source, "needle.diameter", raw.get("diameter", d.diameter), minimum=0.0),
        clearance=number(source, "needle.clearance", raw.get("clearance", d.clearance), minimum=0.0),
        max_length=number(source, "needle.max_length", raw.get("max_length", d.max_length), minimum=0.0,
                          strict=True),
    )


def _force_model(source: str, raw: Any, needle: Needle, base_dir: Path | None) -> ForceParams:
    """Presets take the needle's kappa_max; explicit parameters must agree with it."""
    if isinstance(raw, str) and raw in params_mod.PRESETS:
        return dataclasses.replace(params_mod.PRESETS[raw], kappa_max=needle.kappa_max)
    if isinstance(raw, str):
        p = Path(raw)
        if base_dir is not None and not p.is_absolute():
            p = base_dir / p
        if not p.exists():
            known = ", ".join(params_mod.PRESETS)
            raise InputError(source, "force_model",
                             f"unknown preset or missing file {raw!r} (presets: {known})")
        model = params_mod.load(p)
    elif isinstance(raw, Mapping):
        model = params_mod.from_dict(raw, f"{source}: force_model")
    else:
        raise InputError(source, "force_model", f"expected a preset name or parameter object, got {raw!r}")
    if abs(model.kappa_max - needle.kappa_max) > 1e-9 * needle.kappa_max:
        raise InputError(source, "force_model.kappa_max",
                         f"{model.kappa_max:g} differs from needle.kappa_max {needle.kappa_max:g}")
    return model


def check_feasible(scene: Scene) -> None:
    """Reject scenes no plan can satisfy (points in obstacles or outside bounds, too far)."""
    src = scene.source
    r = scene.needle.tube_radius
    points = [("target.position", scene.target)]
    if scene.skin is None:  # a skin region keeps its admissible points clear itself
        points.append(("insertion.position", scene.insertion))
    for name, point in points:
        if np.any(point < scene.bounds_low) or np.any(point > scene.bounds_high):
            raise InputError(src, name, "lies outside the workspace bounds")
        for i, ob in enumerate(scene.obstacles):
            if ob.keeps_clear(point[None, :], r)[0]:  # (a segmentation's field is built only to say why not)
                continue
            gap = float(ob.clearance(point[None, :])[0])
            if gap <= r:
                where = "inside" if gap < 0 else "too close to"
                raise InputError(src, name, f"{where} obstacles[{i}] (gap {gap:.3f} mm, needs > {r:g} mm)")
    if scene.insertion_radius > 0 and float(np.dot(scene.target - scene.insertion,
                                                   scene.insertion_direction)) <= 0:
        raise InputError(src, "target.position", "lies outside the body (behind the insertion patch)")
    if scene.skin is not None:
        return
    dist = float(np.linalg.norm(scene.target - scene.insertion)) - scene.insertion_radius
    if dist > scene.needle.max_length:
        raise InputError(src, "needle.max_length", f"target is {dist:.1f} mm from the insertion site, "
                         f"beyond {scene.needle.max_length:g} mm")
    if dist <= scene.insertion_tolerance:
        raise InputError(src, "target.position", "coincides with the insertion site")


def load(path: str | Path) -> Scene:
    """Read a scene file (YAML or JSON)."""
    path = Path(path)
    text = read_text(path)
    try:
        obj = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(str(path), "", f"not valid YAML{line}") from None
    return from_dict(obj, str(path), path.parent)


def save(path: str | Path, scene: Scene) -> None:
    """Write a scene as YAML (atomically); positions read from markups files are written as the
    resolved RAS numbers, so the saved scene no longer depends on those files."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(scene.to_dict(), sort_keys=False))
    tmp.replace(path)
