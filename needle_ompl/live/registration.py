"""The tracker's reference frame to the scene's RAS (``--registration``): ReferenceToRAS, 4x4.

Read from a 4x4 in JSON (``{"matrix": [[...] x4]}`` or the bare list; maps reference mm to RAS
mm), or from a Slicer linear transform saved as ITK text (``.tfm``/``.txt``: ``Parameters:`` 9
matrix entries row by row then the translation, ``FixedParameters:`` the centre c; ITK's
y = A (x - c) + c + t). Slicer writes a transform's *from-parent* direction (the resampling
convention) in LPS, so the file's matrix F in LPS gives ReferenceToRAS = (D F D)^-1 with
D = diag(-1, -1, 1, 1). The rotation part must be rigid (orthonormal, det 1, within 1e-3).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from .reading_gate import rigid_problem

LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
ITK_TYPES = ("AffineTransform_double_3_3", "AffineTransform_float_3_3",
             "MatrixOffsetTransformBase_double_3_3", "MatrixOffsetTransformBase_float_3_3")


def read_registration(path: str | None) -> np.ndarray:
    """ReferenceToRAS from ``path`` (identity when None); InputError naming file and field."""
    if path is None:
        return np.eye(4)
    p = Path(path)
    if not p.is_file():
        raise InputError(path, "", "no such registration file")
    m = _read_json(p) if p.suffix.lower() == ".json" else _read_itk(p)
    _check_rigid(m, path)
    return m


def _read_json(p: Path) -> np.ndarray:
    try:
        obj = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(str(p), "", f"not JSON ({e})") from e
    raw = obj.get("matrix") if isinstance(obj, dict) else obj
    try:
        m = np.array(raw, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(str(p), "matrix", "not a 4x4 list of numbers") from e
    if m.shape != (4, 4):
        raise InputError(str(p), "matrix", f"shape {m.shape}, expected 4x4")
    return m


def _read_itk(p: Path) -> np.ndarray:
    fields: dict[str, str] = {}
    for line in p.read_text(errors="replace").splitlines():
        key, sep, value = line.partition(":")
        if sep and not key.startswith("#"):
            fields.setdefault(key.strip(), value.strip())
    kind = fields.get("Transform")
    if kind is None:
        raise InputError(str(p), "Transform", "not an ITK transform file (no 'Transform:' line)")
    if kind not in ITK_TYPES:
        raise InputError(str(p), "Transform", f"{kind!r}: only affine (matrix-offset) transforms are read")
    try:
        par = np.array(fields["Parameters"].split(), float)
        fixed = np.array(fields.get("FixedParameters", "0 0 0").split(), float)
    except (KeyError, ValueError) as e:
        raise InputError(str(p), "Parameters", "missing or not numbers") from e
    if par.size != 12 or fixed.size != 3:
        raise InputError(str(p), "Parameters", f"{par.size} parameters and {fixed.size} fixed, "
                         "expected 12 and 3")
    A, t = par[:9].reshape(3, 3), par[9:]
    F = np.eye(4)
    F[:3, :3], F[:3, 3] = A, t + fixed - A @ fixed
    return np.linalg.inv(LPS @ F @ LPS)


def _check_rigid(m: np.ndarray, path: str) -> None:
    """InputError unless ``m`` is rigid as a tip reading must be (:func:`.reading_gate.rigid_problem`)
    with the last row 0 0 0 1."""
    problem = rigid_problem(m)
    if problem is None and not np.abs(m[3] - [0.0, 0.0, 0.0, 1.0]).max() <= 1e-12:  # NaN fails too
        problem = "last row not 0 0 0 1"
    if problem is not None:
        raise InputError(path, "matrix", f"not a rigid transform: {problem}")
