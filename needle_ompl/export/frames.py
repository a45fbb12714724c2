"""The coordinate system an export is written in: RAS or LPS, millimetres.

Plans of image-based scenes live in RAS (right, anterior, superior; the NIfTI convention the
segmentation import converts to); plans of synthetic scenes (spheres) live in the scene's own
frame, which the export then labels RAS unchanged. LPS = diag(-1, -1, 1) RAS: x and y change
sign, z stays; the map is its own inverse and a proper rotation (det +1), so it keeps the
winding, hence the outward orientation, of a surface.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

COORDINATE_SYSTEMS: tuple[str, ...] = ("RAS", "LPS")
"""Systems Slicer reads from markups (``coordinateSystem``) and model headers (``SPACE=``)."""
_SIGNS = {"RAS": np.array([1.0, 1.0, 1.0]), "LPS": np.array([-1.0, -1.0, 1.0])}


def coordinate_system(name: str, source: str = "--coordinate-system") -> str:
    """``name`` as one of :data:`COORDINATE_SYSTEMS` (any case), else InputError naming ``source``."""
    system = str(name).upper()
    if system not in COORDINATE_SYSTEMS:
        raise InputError(source, "", f"expected one of {', '.join(COORDINATE_SYSTEMS)}, got {name!r}")
    return system


def from_world(points: np.ndarray, system: str) -> np.ndarray:
    """World (RAS) points (..., 3) in mm expressed in ``system``: LPS negates x and y."""
    return np.asarray(points, float) * _SIGNS[system]


def to_world(points: np.ndarray, system: str) -> np.ndarray:
    """Points (..., 3) given in ``system`` back in the world (RAS) frame (the same sign flip)."""
    return np.asarray(points, float) * _SIGNS[system]
