"""A plan as the controller executes it: forward arcs whose bevel direction is fixed in space.

An :class:`Arc` is (kappa, length, bend): ``bend`` is the unit world direction the tip bends
toward at the arc's start, or None when the arc continues the previous one (no needle
rotation). The controller turns it into a bevel angle in the frame it believes the tip has
(:func:`bevel_angle`), so a plan made from one tip estimate stays meaningful after the estimate
is corrected. With no error anywhere the angles are the plan's own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..path import NeedlePath
from ..planners.rgrrt_tree import backward_arc

SAME_ANGLE = 1e-12
"""rad: bevel angles closer than this are one (no rotation between two arcs)."""


@dataclass(frozen=True)
class Arc:
    """A forward control: curvature (1/mm), length (mm), bend direction at its start or None."""

    kappa: float
    length: float
    bend: np.ndarray | None


def arc_apply(p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The frame after one forward arc from (p, R): :func:`needle_ompl.geometry.arc_apply`
    through the planner's compiled kernel (the simulator applies hundreds of thousands)."""
    return backward_arc(p, R, kappa, phi, -length)


def bend_direction(R: np.ndarray, phi: float) -> np.ndarray:
    """The world direction of bevel angle phi in frame R: R (cos phi, sin phi, 0)."""
    return R[:, 0] * math.cos(phi) + R[:, 1] * math.sin(phi)


def bevel_angle(bend: np.ndarray, R: np.ndarray) -> float:
    """The bevel angle in frame R that bends toward ``bend`` (its projection on R's x-y plane)."""
    return math.atan2(float(bend @ R[:, 1]), float(bend @ R[:, 0]))


def same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2.0 * math.pi)) < SAME_ANGLE


def arcs_of_path(path: NeedlePath) -> list[Arc]:
    """The path's segments as arcs; a segment with the previous one's curvature and bevel angle
    continues it (merged), so the arcs are the path's distinct controls."""
    out: list[Arc] = []
    prev: tuple[float, float] | None = None
    for (_, R), k, phi, ell in zip(path.frames()[:-1], path.curvature, path.bend_angle, path.length,
                                   strict=True):
        k, phi, ell = float(k), float(phi), float(ell)
        if prev is not None and prev[0] == k and same_angle(prev[1], phi):
            last = out[-1]
            out[-1] = Arc(last.kappa, last.length + ell, last.bend)
        else:
            out.append(Arc(k, ell, bend_direction(R, phi)))
        prev = (k, phi)
    return out


def merged_segments(kappa: np.ndarray, phi: np.ndarray, length: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consecutive steps with equal curvature and bevel angle joined into one segment."""
    ks, ps, ls = [], [], []
    for k, p, ell in zip(kappa, phi, length, strict=True):
        if ks and ks[-1] == k and same_angle(ps[-1], p):
            ls[-1] += float(ell)
        else:
            ks.append(float(k))
            ps.append(float(p))
            ls.append(float(ell))
    return np.array(ks), np.array(ps), np.array(ls)
