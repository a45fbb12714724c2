"""Heterogeneous tissue along the needle: piecewise-constant (mu_rot, mu_norot, f_c) in space.

A scene's ``tissue`` entries give labels of its segmentation their own friction and
compression; everywhere else (other labels, background, outside the image) the force model's
constants hold. The force closed form is exact per constant piece, so every planner edge (and
every path segment) of length l is cut into m = ceil(l / PIECE) equal pieces, each taking the
tissue at its midpoint; consecutive pieces with equal values merge. The rule is symmetric
(equal pieces from either end), so a planner building an edge backward and a path split forward
agree piece for piece, and OMPL's propagator (steps of PIECE) sees the same pieces.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .force import Tissue, edge_step
from .geometry import arc_points
from .params import ForceParams
from .path import NeedlePath

PIECE = 0.5
"""Longest piece (mm) of constant tissue along an edge (= OMPL's propagation step)."""


class TissueField:
    """(mu_rot, mu_norot, f_c) at world points from a label lookup and a table of entries."""

    def __init__(self, lookup: Any, entries: Sequence[dict[str, Any]], params: ForceParams) -> None:
        rows = []
        for e in entries:
            mu_r = e.get("mu", e.get("mu_rot"))
            mu_n = e.get("mu", e.get("mu_norot"))
            if params.is_single and mu_r != mu_n:
                raise ValueError("a single-parameter model needs one mu per tissue")
            rows.append((float(mu_r), float(mu_n), float(e["f_c"])))
        rows.append((params.mu_rot, params.mu_norot, params.f_c))  # index -1: the model's own
        self.lookup = lookup
        self.table = np.array(rows, float)
        self.params = params

    def values(self, points: np.ndarray) -> np.ndarray:
        """(m, 3) rows (mu_rot, mu_norot, f_c) at world points (m, 3)."""
        return self.table[self.lookup.tissue_at(np.asarray(points, float).reshape(-1, 3))]

    def arc_pieces(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float,
                   length: float) -> tuple[np.ndarray, np.ndarray]:
        """Pieces of the arc of signed ``length`` from (p, R), in the order it is run:
        (piece lengths (k,), values (k, 3)), equal neighbours merged."""
        m = max(1, math.ceil(abs(length) / PIECE - 1e-9))
        mids = (np.arange(m) + 0.5) * (length / m)
        pts, _ = arc_points(p, R, kappa, phi, mids)
        vals = self.values(pts)
        keep = np.ones(m, bool)
        keep[1:] = np.any(vals[1:] != vals[:-1], axis=1)
        starts = np.flatnonzero(keep)
        counts = np.diff(np.append(starts, m))
        return counts * (abs(length) / m), vals[starts]

    def edge_step(self, n_rot: float, n_norot: float, cost: float, p: np.ndarray, R: np.ndarray,
                  kappa: float, phi: float, length: float) -> tuple[float, float, float]:
        """:func:`needle_ompl.force.edge_step` for a backward edge of ``length`` mm from (p, R)
        through the tissue it crosses (tip-side piece first)."""
        P = self.params
        lens, vals = self.arc_pieces(p, R, kappa, phi, -length)
        for ell, (mu_r, mu_n, f_c) in zip(lens, vals, strict=True):
            n_rot, n_norot, cost = edge_step(n_rot, n_norot, cost, kappa, float(ell), P.kappa_max,
                                             P.F_p_rot, P.F_p_norot, float(mu_r), float(mu_n), float(f_c),
                                             P.is_single)
        return n_rot, n_norot, cost

    def split(self, path: NeedlePath) -> NeedlePath:
        """The same path with segments cut where the tissue changes, carrying its Tissue."""
        kap, phi, ell, vals = [], [], [], []
        for (p, R), k, b, L in zip(path.frames()[:-1], path.curvature, path.bend_angle, path.length,
                                   strict=True):
            lens, v = self.arc_pieces(p, R, float(k), float(b), float(L))
            kap += [k] * lens.size
            phi += [b] * lens.size
            ell += lens.tolist()
            vals.append(v)
        v = np.vstack(vals)
        # bend angles are measured in the frame at each segment's start; with no roll along an
        # arc, the frame at a cut is the parallel transport, so the same angle continues the arc
        return NeedlePath(np.array(kap), np.array(phi), np.array(ell), path.start_position,
                          path.start_rotation, Tissue(v[:, 0].copy(), v[:, 1].copy(), v[:, 2].copy()))


def field_for(scene: Any) -> TissueField | None:
    """The scene's tissue field, or None when its tissue is uniform (no ``tissue`` entries)."""
    entries = scene.extra.get("tissue") if isinstance(scene.extra, dict) else None
    if not entries:
        return None
    from .anatomy.tissue import tissue_lookup

    lookup = tissue_lookup(scene.obstacles, entries)
    return None if lookup is None else TissueField(lookup, entries, scene.force_model)

