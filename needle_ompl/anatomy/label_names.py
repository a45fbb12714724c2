"""Names (and colours) of the labels of a label map, from a names file.

Three formats, told apart by content:

- JSON: an object mapping label numbers to names, ``{"1": "artery", "2": "vein"}``; a value
  may also be ``{"name": "artery", "color": [r, g, b]}`` with components in [0, 1];
- a 3D Slicer colour table (``.ctbl`` / ``.txt``): lines ``LABEL NAME R G B A`` (0-255);
- an ITK-SNAP label description file: lines ``IDX R G B A VIS MSH "LABEL"`` (R, G, B in
  0-255, A in [0, 1]).

``#`` starts a comment line in the two text formats. Label 0 (background) may be named but is
never an obstacle by default. Every problem raises :class:`InputError` naming the file and the
line or key.
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..validate import read_text


@dataclass(frozen=True)
class LabelInfo:
    """A label's name and, when the file gives one, its colour (r, g, b in [0, 1])."""

    name: str
    colour: tuple[float, float, float] | None = None


def read_label_names(path: str | Path) -> dict[int, LabelInfo]:
    """Label number -> :class:`LabelInfo` from a names file (module docstring)."""
    path = Path(path)
    text = read_text(path)
    if text.lstrip().startswith(("{", "[")):
        return _json_names(str(path), text)
    rows = [(n, line) for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise InputError(str(path), "", "no label lines (expected JSON, a Slicer colour table or an "
                         "ITK-SNAP label description)")
    out: dict[int, LabelInfo] = {}
    for n, line in rows:
        label, info = _text_row(str(path), n, line)
        if label in out:
            raise InputError(str(path), f"line {n}", f"label {label} is named twice")
        out[label] = info
    return out


def _json_names(source: str, text: str) -> dict[int, LabelInfo]:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(source, "", f"not valid JSON (line {exc.lineno})") from None
    if not isinstance(obj, dict):
        raise InputError(source, "", "expected a JSON object mapping label numbers to names, "
                         f"got {type(obj).__name__}")
    out: dict[int, LabelInfo] = {}
    for key, value in obj.items():
        try:
            label = int(key)
        except ValueError:
            raise InputError(source, key, "keys must be label numbers") from None
        if label < 0:
            raise InputError(source, key, "labels must be >= 0")
        if isinstance(value, str):
            out[label] = LabelInfo(_name(source, key, value))
        elif isinstance(value, dict) and isinstance(value.get("name"), str):
            out[label] = LabelInfo(_name(source, key, value["name"]),
                                   _colour(source, f"{key}.color", value.get("color"), 1.0))
        else:
            raise InputError(source, key, f"expected a name or {{name, color}}, got {value!r}")
    return out


def _text_row(source: str, n: int, line: str) -> tuple[int, LabelInfo]:
    try:
        parts = shlex.split(line)
    except ValueError:
        raise InputError(source, f"line {n}", "unbalanced quotes") from None
    where = f"line {n}"
    if len(parts) == 8 and '"' in line:  # ITK-SNAP: IDX R G B A VIS MSH "LABEL"
        label = _int(source, where, parts[0])
        return label, LabelInfo(_name(source, where, parts[7]),
                                _colour(source, where, parts[1:4], 255.0))
    if len(parts) >= 2:  # Slicer colour table: LABEL NAME [R G B [A]]
        label = _int(source, where, parts[0])
        colour = _colour(source, where, parts[2:5], 255.0) if len(parts) >= 5 else None
        return label, LabelInfo(_name(source, where, parts[1]), colour)
    raise InputError(source, where, f"expected LABEL NAME R G B A or IDX R G B A VIS MSH \"LABEL\", "
                     f"got {line!r}")


def _int(source: str, where: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(source, where, f"label must be an integer, got {text!r}") from None
    if value < 0:
        raise InputError(source, where, "labels must be >= 0")
    return value


def _name(source: str, where: str, name: str) -> str:
    name = name.strip()
    if not name:
        raise InputError(source, where, "empty name")
    return name


def _colour(source: str, where: str, raw: object, scale: float) -> tuple[float, float, float] | None:
    if raw is None:
        return None
    try:
        rgb = tuple(float(v) / scale for v in raw)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise InputError(source, where, f"colour must be three numbers, got {raw!r}") from None
    if len(rgb) != 3 or not all(0.0 <= v <= 1.0 for v in rgb):
        raise InputError(source, where, f"colour components must lie in [0, {scale:g}], got {raw!r}")
    return rgb  # type: ignore[return-value]
