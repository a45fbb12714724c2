"""Where a needle of a scene can be: the world box every point of a plan lies in.

Every point x of a plan's needle lies on the shaft from its base b to its tip at the target t,
a curve of length <= L = ``max_length``; the base lies within R of the insertion site c (R: the
patch radius, or the insertion tolerance without a patch). A chord is never longer than its
arc, so |x - b| + |x - t| <= L and, with |x - c| <= |x - b| + R,

    |x - c| + |x - t| <= L + R,

an ellipsoid with foci c and t and semi-major axis a = (L + R) / 2 (semi-minor
b = sqrt(a^2 - |t - c|^2 / 4)). :class:`Reach` is that ellipsoid's axis-aligned bounding box
(half-extent sqrt(a^2 u_k^2 + b^2 (1 - u_k^2)) along world axis k, u the unit focal axis),
cut to the scene's bounds and grown by ``margin`` (the tube radius, the checks' safety margin
and a few voxels, so that every obstacle voxel a tube check can touch is inside).
:func:`.grid.index_box` turns that world box into the index box of a grid that covers it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reach:
    """Target and insertion site (mm), base tolerance R and maximum length L (mm), the scene's
    bounds and the margin (mm)."""

    target: np.ndarray
    insertion: np.ndarray
    base_radius: float
    max_length: float
    bounds_low: np.ndarray
    bounds_high: np.ndarray
    margin: float

    def world_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the reachable ellipsoid's box, within bounds, grown by the margin."""
        t, c = np.asarray(self.target, float), np.asarray(self.insertion, float)
        a = 0.5 * (self.max_length + self.base_radius)
        f = 0.5 * float(np.linalg.norm(t - c))
        b = math.sqrt(max(a * a - f * f, 0.0))
        u = (t - c) / (2.0 * f) if f > 0 else np.zeros(3)
        half = np.sqrt(a * a * u * u + b * b * (1.0 - u * u))
        mid = 0.5 * (t + c)
        low = np.maximum(mid - half, self.bounds_low) - self.margin
        high = np.minimum(mid + half, self.bounds_high) + self.margin
        return low, high
