"""Points placed in 3D Slicer, read from a markups file into the world frame (RAS, mm).

Two file formats, told apart by name (``.fcsv``: the CSV one; anything else is read as JSON):

- **Markups JSON** (``.mrk.json``, markups schema v1.0.x): a top-level ``markups`` list; each
  markup has a ``type`` (``Fiducial`` for a point list; ``Curve``, ``Line``, ... are not point
  lists and are skipped), a ``coordinateSystem`` (``LPS`` or ``RAS``; absent means LPS, the
  schema's default and what Slicer's reader assumes; Slicer 5 writes LPS), optional
  ``coordinateUnits`` (must be mm) and ``controlPoints``, each with a ``label`` and a
  ``position`` [x, y, z]. A control point whose ``positionStatus`` is ``undefined`` or
  ``preview`` has not been placed: it keeps its index but cannot be selected.
- **Legacy fiducial CSV** (``.fcsv``): header lines ``# Markups fiducial file version = 4.11``,
  ``# CoordinateSystem = LPS`` and ``# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,...``,
  then one row per point. As in Slicer's reader the columns are fixed (x, y, z in columns 2-4,
  the label in column 12; later columns are ignored) and fields may be double-quoted. The
  coordinate system is ``RAS`` or ``LPS``, or the numbers older Slicer versions wrote (0 = RAS,
  1 = LPS, vtkMRMLMarkupsStorageNode); without the line it is LPS, the reader's default since
  Slicer 5. A file without the version line (Slicer 3) is refused.

LPS points become RAS by negating x and y: (x, y, z)_RAS = (-x, -y, z)_LPS.

A **reference** names one point: ``FILE`` (the file must hold exactly one control point),
``FILE#LABEL`` (the control point with exactly that label) or ``FILE#INDEX`` (a selector of
digits only: the 0-based index over every control point of the file's point lists, in file
order). The file part ends at the first ``#``, unless the whole reference is an existing file.
The control points counted are those of the point lists only, so in a file written by
``needle-ompl export --slicer`` index 0 is the insertion point and the last one the target.

Every problem (missing file, not JSON, no ``markups`` list, no control points, a label not found
or shared, an index out of range, a position that is not 3 finite numbers, an unknown coordinate
system or unit) raises :class:`~needle_ompl.errors.InputError` naming the file.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..validate import read_text

POINT_LIST = "Fiducial"
"""The JSON ``type`` of a point list (Slicer's Markups > Point List)."""
LPS_TO_RAS = np.array([-1.0, -1.0, 1.0])
"""Per-axis signs from LPS to RAS (the map is its own inverse)."""
INSERTION_LABELS = ("insertion", "entry")
TARGET_LABELS = ("target",)
"""Labels (compared in lower case) :func:`insertion_and_target` looks for."""
_SYSTEMS = {"RAS": "RAS", "LPS": "LPS", "0": "RAS", "1": "LPS"}
_UNPLACED = ("undefined", "preview")
_FCSV_X, _FCSV_LABEL = 1, 11
_SHOWN = 8
"""Labels listed at most in a message."""


@dataclass(frozen=True, eq=False)
class ControlPoint:
    """One control point of a point list: its label, RAS position (mm; None when not placed),
    and where it is in the file (``field``: ``markups[0].controlPoints[2]`` or ``line 5``)."""

    label: str
    position: np.ndarray | None
    field: str


def read_points(path: str | Path) -> tuple[ControlPoint, ...]:
    """Every control point of the point lists in a markups file, in file order, in RAS mm."""
    path = Path(path)
    text = read_text(path)
    if path.name.lower().endswith(".fcsv"):
        return _fcsv_points(str(path), text)
    return _json_points(str(path), text)


def split_reference(reference: str, base_dir: str | Path | None = None) -> tuple[Path, str | None]:
    """(file, selector or None) of ``FILE``, ``FILE#LABEL`` or ``FILE#INDEX``; a relative file is
    taken relative to ``base_dir`` when given."""
    base = Path(base_dir) if base_dir is not None else Path()
    whole = base / reference
    if "#" in reference and not whole.is_file():
        name, _, selector = reference.partition("#")
        return base / name, selector
    return whole, None


def resolve(reference: str, base_dir: str | Path | None = None) -> np.ndarray:
    """The RAS position (mm) of the point a reference names (module docstring)."""
    path, selector = split_reference(reference, base_dir)
    source = str(path)
    if selector is not None and not selector.strip():
        raise InputError(source, "", "nothing after '#' (give FILE#LABEL or FILE#INDEX)")
    points = _nonempty(source, read_points(path))
    if selector is None:
        if len(points) != 1:
            raise InputError(source, "", f"holds {len(points)} control points ({_labels(points)}); "
                             "select one with FILE#LABEL or FILE#INDEX")
        return _placed(source, points[0])
    if selector.isdigit():
        index = int(selector)
        if index >= len(points):
            raise InputError(source, f"#{selector}", f"index out of range: the file holds {len(points)} "
                             f"control points (0..{len(points) - 1})")
        return _placed(source, points[index])
    return _placed(source, _by_label(source, points, selector))


def insertion_and_target(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(insertion, target) RAS positions (mm) from the point lists of one markups file.

    The points labelled ``insertion`` or ``entry`` and ``target`` (case-insensitive, surrounding
    blanks ignored; each must occur exactly once), or, when no point carries one of these labels
    and the file holds exactly two points, the first as insertion and the second as target.
    """
    source = str(path)
    points = _nonempty(source, read_points(path))
    roles = {"insertion": [p for p in points if p.label.strip().lower() in INSERTION_LABELS],
             "target": [p for p in points if p.label.strip().lower() in TARGET_LABELS]}
    if not roles["insertion"] and not roles["target"]:
        if len(points) != 2:
            raise InputError(source, "", f"expected points labelled insertion (or entry) and target, or "
                             f"exactly two points (insertion first), got {len(points)} ({_labels(points)})")
        return _placed(source, points[0]), _placed(source, points[1])
    chosen = []
    for role, found in roles.items():
        wanted = " or ".join(INSERTION_LABELS if role == "insertion" else TARGET_LABELS)
        if not found:
            raise InputError(source, "", f"no point labelled {wanted} ({_labels(points)})")
        if len(found) > 1:
            raise InputError(source, "", f"{len(found)} points labelled {wanted} "
                             f"({', '.join(p.field for p in found)}); keep one")
        chosen.append(_placed(source, found[0]))
    return chosen[0], chosen[1]


def _json_points(source: str, text: str) -> tuple[ControlPoint, ...]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(source, "", f"not valid JSON (line {exc.lineno}); a markups file is a Slicer "
                         ".mrk.json or .fcsv") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list):
        raise InputError(source, "markups", "not a Slicer markups file (no top-level 'markups' list)")
    out: list[ControlPoint] = []
    for i, markup in enumerate(doc["markups"]):
        where = f"markups[{i}]"
        if not isinstance(markup, dict):
            raise InputError(source, where, f"expected an object, got {type(markup).__name__}")
        if markup.get("type") != POINT_LIST:
            continue
        system = _system(source, f"{where}.coordinateSystem", markup.get("coordinateSystem", "LPS"))
        _millimetres(source, f"{where}.coordinateUnits", markup.get("coordinateUnits", "mm"))
        points = markup.get("controlPoints", [])
        if not isinstance(points, list):
            raise InputError(source, f"{where}.controlPoints", "expected a list")
        for j, cp in enumerate(points):
            field = f"{where}.controlPoints[{j}]"
            if not isinstance(cp, dict):
                raise InputError(source, field, f"expected an object, got {type(cp).__name__}")
            label = cp.get("label", "")
            if not isinstance(label, str):
                raise InputError(source, f"{field}.label", f"expected a string, got {label!r}")
            position = None
            if cp.get("positionStatus", "defined") not in _UNPLACED:
                position = _position(source, f"{field}.position", cp.get("position"), system)
            out.append(ControlPoint(label, position, field))
    return tuple(out)


def _fcsv_points(source: str, text: str) -> tuple[ControlPoint, ...]:
    header: dict[str, str] = {}
    rows: list[tuple[int, str]] = []
    for n, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            name, sep, value = line[1:].partition("=")
            if sep:
                header.setdefault(name.strip(), value.strip())
        elif line.strip():
            rows.append((n, line))
    if "Markups fiducial file version" not in header:
        raise InputError(source, "", "no '# Markups fiducial file version = ...' line (not a Slicer 4/5 "
                         ".fcsv file)")
    system = _system(source, "CoordinateSystem", header.get("CoordinateSystem", "LPS"))
    out: list[ControlPoint] = []
    for n, line in rows:
        fields = next(csv.reader([line], skipinitialspace=False))
        field = f"line {n}"
        if len(fields) < _FCSV_X + 3:
            raise InputError(source, field, f"expected id,x,y,z,... got {line!r}")
        try:
            raw = [float(v) for v in fields[_FCSV_X:_FCSV_X + 3]]
        except ValueError:
            raise InputError(source, field, f"position must be 3 numbers, got "
                             f"{','.join(fields[_FCSV_X:_FCSV_X + 3])!r}") from None
        label = fields[_FCSV_LABEL] if len(fields) > _FCSV_LABEL else ""
        out.append(ControlPoint(label, _position(source, field, raw, system), field))
    return tuple(out)


def _system(source: str, field: str, value: Any) -> str:
    system = _SYSTEMS.get(str(value).strip().upper())
    if system is None:
        raise InputError(source, field, f"unknown coordinate system {value!r} (expected LPS or RAS)")
    return system


def _millimetres(source: str, field: str, value: Any) -> None:
    code = value[0] if isinstance(value, list) and value else value
    if code != "mm":
        raise InputError(source, field, f"coordinates in {value!r}; only mm is read")


def _position(source: str, field: str, value: Any, system: str) -> np.ndarray:
    ok = isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 3 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok:
        raise InputError(source, field, f"expected a position of 3 finite numbers, got {value!r}")
    p = np.array(value, dtype=float)
    return p * LPS_TO_RAS if system == "LPS" else p


def _nonempty(source: str, points: tuple[ControlPoint, ...]) -> tuple[ControlPoint, ...]:
    if not points:
        raise InputError(source, "", f"no control points in a point list (markups type {POINT_LIST})")
    return points


def _by_label(source: str, points: tuple[ControlPoint, ...], label: str) -> ControlPoint:
    found = [(i, p) for i, p in enumerate(points) if p.label == label]
    if not found:
        raise InputError(source, f"#{label}", f"no control point labelled {label!r} ({_labels(points)})")
    if len(found) > 1:
        raise InputError(source, f"#{label}", f"label is ambiguous: control points "
                         f"{', '.join(str(i) for i, _ in found)} share it (select by index instead)")
    return found[0][1]


def _placed(source: str, point: ControlPoint) -> np.ndarray:
    if point.position is None:
        raise InputError(source, point.field, f"control point {point.label!r} has not been placed "
                         "(positionStatus undefined or preview)")
    return point.position.copy()


def _labels(points: tuple[ControlPoint, ...]) -> str:
    names = [repr(p.label) for p in points[:_SHOWN]]
    more = f", ... {len(points) - _SHOWN} more" if len(points) > _SHOWN else ""
    return "labels " + ", ".join(names) + more
