"""The running peak M(x): the largest f_perp over every shape of an insertion up to tip depth x.

Follow-the-leader, the shape with the tip at depth x is the commanded path's prefix of length x,
and its peak f_perp is :func:`needle_ompl.force.shape_cost` (the tip segment's parameter set,
the larger of the two on a duty-cycled tip). A run whose shearing threshold is T shears at the
first depth where that peak exceeds T, so with the running maximum

    M(x) = max_{0 < y <= x} shape_cost(prefix(y)),

the shearing depth is D(T) = inf{x : M(x) > T} and P(D <= x) = P(T < M(x)). Within a segment the
shape's peak is continuous and non-decreasing in x (the tip force is that segment's F_p); where
a segment of the other rotation state starts it jumps (every n along the shaft changes with the
tip force), up or down. :func:`peak_curve` samples M on nodes: every segment's two ends plus a
grid of spacing <= ``step`` inside a depth window. A segment join appears twice, the shape just
before it (tip at the end of the earlier segment) then the shape just after it (tip at the start
of the later one, zero length in it): M's jump there is the gap between the two twins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import force
from ..params import ForceParams

AT_TOL = 1e-6
"""mm: a depth this close to a segment join counts as the join (:meth:`PeakCurve.at`)."""


def tip_segment_peaks(kappa: np.ndarray, length: np.ndarray, params: ForceParams, k: int,
                      u: np.ndarray) -> np.ndarray:
    """Peak f_perp (mN/mm) of the shapes whose tip lies ``u`` (mm, an array) into segment ``k``.

    The tip segment is the shape's last, n runs from n(tip) = F_p back through it and every
    full segment before it (:func:`needle_ompl.force.proximal_force`); n is monotone on each
    segment, so the peak is the largest kappa_j n(start of j).
    """
    u = np.asarray(u, float)
    out = np.zeros(u.shape)
    for track in force.end_tracks(kappa[k:k + 1], params):
        F_p, mu = params.track(track)
        n = force.proximal_force(F_p, kappa[k], u, mu, params.f_c)
        with np.errstate(invalid="ignore"):
            peak = kappa[k] * n if kappa[k] > 0.0 else np.zeros(u.shape)
            for j in range(k - 1, -1, -1):
                n = force.proximal_force(n, kappa[j], length[j], mu, params.f_c)
                if kappa[j] > 0.0:
                    peak = np.maximum(peak, kappa[j] * n)
        out = np.maximum(out, peak)
    return out


@dataclass(frozen=True)
class PeakCurve:
    """Nodes (depth x mm, non-decreasing; twins at joins) and the running peak M (mN/mm) there.

    The first node is depth 0 (the shape of zero length: M = kappa_1 F_p), the last the whole
    insertion (M = its bottleneck cost).
    """

    depth: np.ndarray
    peak: np.ndarray

    @property
    def largest(self) -> float:
        """M at the end of the insertion: the whole insertion's bottleneck (mN/mm)."""
        return float(self.peak[-1])

    def at(self, x: float) -> tuple[float, float]:
        """(M(x-), M(x+)) from the nodes within ``AT_TOL`` of depth x (there must be one; the
        two differ only at a jump)."""
        idx = np.flatnonzero(np.abs(self.depth - x) <= AT_TOL)
        if idx.size == 0:
            raise ValueError(f"no node at depth {x} mm (give it a window there)")
        return float(self.peak[idx[0]]), float(self.peak[idx[-1]])


def peak_curve(kappa: np.ndarray, length: np.ndarray, params: ForceParams, step: float,
               window: tuple[float, float] | None = None) -> PeakCurve:
    """M on every segment end, and every ``step`` mm (or less) inside ``window`` (default: the
    whole insertion); a node at each window end too. Within a segment the shape's peak is
    non-decreasing, so the running maximum over the nodes is M's exact value at every node."""
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    bounds = np.concatenate([[0.0], np.cumsum(length)])
    lo, hi = (0.0, float(bounds[-1])) if window is None else window
    xs, ms = [], []
    for k in range(kappa.size):
        a, b = max(lo, bounds[k]), min(hi, bounds[k + 1])
        inner = np.zeros(0)
        if b >= a:
            count = max(1, math.ceil((b - a) / step))
            inner = np.linspace(a, b, count + 1) - bounds[k]
        u = np.sort(np.clip(np.concatenate([[0.0], inner, [length[k]]]), 0.0, length[k]))
        u = u[np.concatenate([[True], np.diff(u) > 1e-9])]
        u[-1] = length[k]
        xs.append(bounds[k] + u)
        xs[-1][-1] = bounds[k + 1]
        ms.append(tip_segment_peaks(kappa, length, params, k, u))
    return PeakCurve(np.concatenate(xs), np.maximum.accumulate(np.concatenate(ms)))
