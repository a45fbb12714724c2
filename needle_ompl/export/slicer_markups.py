"""A plan, or several, as a 3D Slicer Markups JSON file (``.mrk.json``, markups schema v1.0.3).

Document (``{"@schema": SCHEMA, "markups": [curve, endpoints]}``; the schema requires
``@schema`` and ``markups`` at the top and ``type`` per markup, nothing per control point,
measurement or display):

- ``curve``: ``type: Curve`` whose control points are the plan's centreline points base to tip
  in the requested ``coordinateSystem`` (``coordinateUnits: mm``), locked and with a fixed
  number of control points (so the per-point values below stay aligned). One measurement
  ``{"name": "f_perp", "enabled": true, "units": "mN/mm", "controlPointValues": [...]}`` holds
  f_perp of the final shape per control point; Slicer's curve measurement calculator
  interpolates an enabled measurement with control-point values onto the curve points as a
  point-data array named after it, which Markups > Display > Scalars colours the curve by.
  The schema has no curve type (Slicer keeps it in the scene file, default spline, which
  passes through every control point) and the JSON reader takes no scalar-display settings,
  so colouring is switched on in Slicer (README: ``needle-ompl export``).
- ``endpoints``: ``type: Fiducial`` with two control points, ``insertion`` (the first
  centreline point, where the needle enters) and ``target`` (the last, the tip at the end).

Several plans (:func:`document_of`, ``needle-ompl export A.json B.json ...``): one Curve per
plan as above but named after its file's stem (``plan``, ``plan.2``; a repeated stem gets
`` (2)``, `` (3)``), each with its own f_perp measurement, then one Fiducial list with every
plan's insertion point (labels ``insertion``, ``insertion 2``, ...) and, last, the target they
share once (``target``: the first plan's tip; every other tip must lie within
:data:`TARGET_TOLERANCE` of it). One plan gives exactly :func:`document`.

Display: the curve's line is as thick as the needle (line diameter = glyph size x line
thickness, absolute glyph size), its control-point glyphs half as large so that they stay
inside the line and the scalar colouring shows; no point labels on the curve.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..viz.naming import unique_names
from .centreline import PlanCentreline
from .frames import from_world

SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
          "Resources/Schema/markups-schema-v1.0.3.json#")
"""The ``@schema`` Slicer writes (vtkMRMLMarkupsJsonStorageNode MARKUPS_SCHEMA)."""
MEASUREMENT = "f_perp"
"""Name of the per-control-point measurement (and of the curve scalar array in Slicer)."""
UNITS = "mN/mm"
DEFAULT_DIAMETER = 1.0
"""mm: line diameter of the curve when the plan names no needle."""
CURVE_COLOUR = (230 / 255, 159 / 255, 0.0)
"""The force planner's identity colour in the viewer (Okabe-Ito orange)."""
ENDPOINT_COLOUR = (0.84, 0.16, 0.16)
TARGET_TOLERANCE = 1e-3
"""mm: largest distance between the tips of plans exported together (they share one target)."""


def document(plan: PlanCentreline, system: str) -> dict[str, Any]:
    """The Markups JSON object of ``plan`` with positions in ``system`` (RAS or LPS)."""
    return {"@schema": SCHEMA, "markups": [curve(plan, system), endpoints(plan, system)]}


def dumps(plan: PlanCentreline, system: str) -> str:
    """:func:`document` as JSON text (finite numbers only, full precision)."""
    return json.dumps(document(plan, system), indent=1, allow_nan=False) + "\n"


def document_of(plans: Sequence[PlanCentreline], system: str) -> dict[str, Any]:
    """The Markups JSON object of one or more plans (module docstring); InputError naming a
    plan's file when its tip is not the first plan's target."""
    if len(plans) == 1:
        return document(plans[0], system)
    tip = plans[0].points[-1]
    for plan in plans[1:]:
        gap = float(np.linalg.norm(plan.points[-1] - tip))
        if not gap <= TARGET_TOLERANCE:
            raise InputError(plan.source, "points", f"ends {gap:.3g} mm from the target of {plans[0].source} "
                             "(plans exported together must share their target)")
    names = curve_names(plans)
    curves = [{**curve(plan, system), "name": name} for plan, name in zip(plans, names, strict=True)]
    return {"@schema": SCHEMA, "markups": [*curves, shared_endpoints(plans, names, system)]}


def dumps_of(plans: Sequence[PlanCentreline], system: str) -> str:
    """:func:`document_of` as JSON text (one plan: exactly :func:`dumps`)."""
    return json.dumps(document_of(plans, system), indent=1, allow_nan=False) + "\n"


def curve_names(plans: Sequence[PlanCentreline]) -> list[str]:
    """Each plan's file stem (``plan.2.json`` -> ``plan.2``), a repeat suffixed `` (2)``, ..."""
    return unique_names(Path(plan.source).stem or "plan" for plan in plans)


def curve(plan: PlanCentreline, system: str) -> dict[str, Any]:
    """The centreline Curve with its f_perp measurement."""
    pts = from_world(plan.points, system)
    diameter = plan.diameter or DEFAULT_DIAMETER
    points = [_control_point(i + 1, f"s={s:.1f}", f"s = {s:.3f} mm from the base, "
                             f"f_perp = {f:.6g} {UNITS}", p)
              for i, (p, s, f) in enumerate(zip(pts, plan.s, plan.f_perp, strict=True))]
    return {
        **_header("Curve", f"{plan.label} needle", system, len(points)),
        "controlPoints": points,
        "measurements": [{
            "name": MEASUREMENT,
            "enabled": True,
            "units": UNITS,
            "description": "tissue normal force f_perp = kappa n of the final needle shape "
                           "(Cosserat string, needle-ompl), one value per control point",
            "printFormat": "",
            "controlPointValues": [float(v) for v in plan.f_perp],
        }],
        "display": _display(CURVE_COLOUR, glyph_size=diameter / 2, line_thickness=2.0, labels=False),
    }


def endpoints(plan: PlanCentreline, system: str) -> dict[str, Any]:
    """The Fiducial list: insertion (first centreline point) and target (last)."""
    first, last = from_world(plan.points[[0, -1]], system)
    points = [_control_point(1, "insertion", "needle entry: first centreline point (s = 0 mm)", first),
              _control_point(2, "target", f"needle tip at the end of insertion (s = {plan.length:.3f} mm)",
                             last)]
    display = _display(ENDPOINT_COLOUR, glyph_size=max(2.0, 2 * (plan.diameter or DEFAULT_DIAMETER)),
                       line_thickness=0.2, labels=True)
    return {**_header("Fiducial", f"{plan.label} insertion and target", system, 2), "controlPoints": points,
            "measurements": [], "display": display}


def shared_endpoints(plans: Sequence[PlanCentreline], names: Sequence[str], system: str) -> dict[str, Any]:
    """The Fiducial list of several plans: their insertion points, then the shared target."""
    firsts = from_world(np.array([plan.points[0] for plan in plans]), system)
    target = from_world(plans[0].points[-1], system)
    points = [_control_point(k + 1, "insertion" if k == 0 else f"insertion {k + 1}",
                             f"needle entry of {name}: first centreline point (s = 0 mm)", p)
              for k, (p, name) in enumerate(zip(firsts, names, strict=True))]
    lengths = ", ".join(f"{plan.length:.3f}" for plan in plans)
    points.append(_control_point(len(plans) + 1, "target", "needle tip at the end of insertion, shared by "
                                 f"every plan (L = {lengths} mm)", target))
    diameter = max(plan.diameter or DEFAULT_DIAMETER for plan in plans)
    display = _display(ENDPOINT_COLOUR, glyph_size=max(2.0, 2 * diameter), line_thickness=0.2, labels=True)
    return {**_header("Fiducial", f"{len(plans)} plans: insertion points and target", system, len(points)),
            "controlPoints": points, "measurements": [], "display": display}


def _header(kind: str, name: str, system: str, count: int) -> dict[str, Any]:
    return {"type": kind, "name": name, "coordinateSystem": system, "coordinateUnits": "mm",
            "locked": True, "fixedNumberOfControlPoints": True, "labelFormat": "%N-%d",
            "lastUsedControlPointNumber": count}


def _control_point(number: int, label: str, description: str, position: np.ndarray) -> dict[str, Any]:
    return {"id": str(number), "label": label, "description": description, "associatedNodeID": "",
            "position": [float(x) for x in position], "selected": True, "locked": True,
            "visibility": True, "positionStatus": "defined"}


def _display(colour: tuple[float, float, float], glyph_size: float, line_thickness: float,
             labels: bool) -> dict[str, Any]:
    return {"visibility": True, "opacity": 1.0, "color": list(colour), "selectedColor": list(colour),
            "propertiesLabelVisibility": True, "pointLabelsVisibility": labels, "textScale": 3.0,
            "glyphType": "Sphere3D", "glyphScale": 1.0, "glyphSize": float(glyph_size),
            "useGlyphScale": False, "sliceProjection": False, "lineThickness": float(line_thickness),
            "handlesInteractive": False, "snapMode": "unconstrained"}
