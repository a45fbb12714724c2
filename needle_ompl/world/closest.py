"""What a plan passes close to: the closest approach of its centreline to each obstacle.

Every obstacle of a scene is named as a plan file names it: each structure of a segmentation
by its structure name, any other obstacle by its type and its index in the scene's
``obstacles`` (``sphere 3``). The closest approach of a path x(s) (s: arc length from the
insertion point, mm) to an obstacle with signed distance d (mm, negative inside) is

    distance = min_s d(x(s)),    depth = the s where it is reached,    point = x(depth),

with d = |p - c| - r for a sphere, the per-structure distance of
:mod:`needle_ompl.anatomy.closest` for a segmentation structure (the distance field's surface,
c from the voxel centres), and the obstacle's ``clearance`` otherwise. The distance is measured
from the centreline: the needle's surface is diameter / 2 nearer (every plan keeps
diameter / 2 + clearance from every obstacle). A structure whose surface no point of the path
comes within :data:`RANGE` mm of has no closest approach (``None``).

**Search.** d is evaluated every <= :data:`SPACING` mm along the path. Outside the obstacle d
is 1-Lipschitz along the unit-speed centreline, so between samples s_i < s_i+1 it stays above
(d_i + d_i+1 - (s_i+1 - s_i)) / 2; only the intervals whose bound lies below the least sample
are sampled again, every <= :data:`STEP` mm, so the minimum found is within STEP / 2 of the
true one (much closer at a smooth minimum).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..anatomy.closest import RANGE, structure_distances
from ..anatomy.obstacle import SegmentationObstacle
from ..path import Centreline, NeedlePath
from .obstacles import Obstacle

SPACING = 0.5
"""mm between the first samples of the centreline."""
STEP = 0.01
"""mm between the samples of a refined interval."""
SHOWN = 3
"""Obstacles a summary line names."""

Distance = Callable[[np.ndarray], np.ndarray]
"""Signed distance (m,) in mm of world points (m, 3)."""


@dataclass(frozen=True)
class Approach:
    """The closest approach of a path to one obstacle (module docstring); ``distance``,
    ``depth`` and ``point`` are None for a structure farther than :data:`RANGE`."""

    obstacle: str
    distance: float | None
    depth: float | None
    point: np.ndarray | None

    def to_dict(self) -> dict[str, Any]:
        """The plan-file form (mm, rounded to 1e-3 mm)."""
        return {"obstacle": self.obstacle,
                "distance": None if self.distance is None else round(self.distance, 3),
                "depth": None if self.depth is None else round(self.depth, 3),
                "point": None if self.point is None else [round(float(v), 3) for v in self.point]}


def closest_approaches(path: NeedlePath, obstacles: Sequence[Obstacle]) -> list[Approach]:
    """The closest approach of ``path`` to every obstacle, nearest first (those without one
    last, in scene order)."""
    samples = path.sample(SPACING)
    out = []
    for name, distance, limit in named_distances(obstacles, samples.points):
        d, s = (np.inf, 0.0) if distance is None else closest_along(path, distance, samples)
        if limit is not None and not abs(d) <= limit:
            out.append(Approach(name, None, None, None))
        else:
            out.append(Approach(name, d, s, path.points_at(np.array([s]))[0]))
    return sorted(out, key=lambda a: (a.distance is None, a.distance or 0.0))


def named_distances(obstacles: Sequence[Obstacle], points: np.ndarray
                    ) -> Iterator[tuple[str, Distance | None, float | None]]:
    """(name, signed distance or None, largest distance it knows or None) of every obstacle
    (each structure of a segmentation), for points near ``points`` (m, 3)."""
    for i, ob in enumerate(obstacles):
        if isinstance(ob, SegmentationObstacle):
            for structure, distance in structure_distances(ob, points):
                yield structure.name, distance, RANGE
        else:
            yield f"{ob.to_dict().get('type', 'obstacle')} {i}", ob.clearance, None


def closest_along(path: NeedlePath, distance: Distance, samples: Centreline | None = None
                  ) -> tuple[float, float]:
    """(min_s d(x(s)), its s) along ``path`` by the search of the module docstring;
    ``samples`` (default: every :data:`SPACING` mm) are the first samples."""
    if samples is None:
        samples = path.sample(SPACING)
    s = samples.s
    d = np.asarray(distance(samples.points), float)
    i = int(np.argmin(d))
    best, at = float(d[i]), float(s[i])
    if s.size < 2 or not np.isfinite(best):
        return best, at
    ds = np.diff(s)
    with np.errstate(invalid="ignore"):  # inf - inf between two samples out of range
        cand = np.flatnonzero(0.5 * (d[:-1] + d[1:] - ds) < best)
    n = np.maximum(1, np.ceil(ds[cand] / STEP)).astype(int)
    inside = n - 1  # new samples per interval (its ends are known)
    if not inside.sum():
        return best, at
    which = np.repeat(np.arange(cand.size), inside)
    rank = np.arange(which.size) - np.repeat(np.cumsum(inside) - inside, inside) + 1
    fine = s[cand][which] + ds[cand][which] * rank / n[which]
    fd = np.asarray(distance(path.points_at(fine)), float)
    j = int(np.argmin(fd))
    if fd[j] < best:
        best, at = float(fd[j]), float(fine[j])
    return best, at


def describe(entries: Sequence[Mapping[str, Any]], count: int = SHOWN) -> str:
    """The nearest ``count`` of a plan's ``closest`` entries, as ``rib 4.1 mm at 63 mm, ...``."""
    near = sorted((e for e in entries if e.get("distance") is not None), key=lambda e: e["distance"])
    if not near:
        return f"nothing within {RANGE:g} mm" if entries else "no obstacles"
    return ", ".join(f"{e['obstacle']} {e['distance']:.1f} mm at {e['depth']:.0f} mm" for e in near[:count])
