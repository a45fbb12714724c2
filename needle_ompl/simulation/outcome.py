"""What an executed insertion achieved: where it stopped, how close it came to obstacles and
the forces on its shaft (:func:`outcome`, one results.jsonl record's measurements).

The insertion ends where the controller stopped it, deciding from its estimate of the tip
(:mod:`.run`); target error is the true tip's distance (mm) from the target there and target
angle the angle between the true tip tangent and the scene's arrival direction (None when the
scene leaves it free).
Clearance: per obstacle, the smallest signed distance from the shaft's centreline (sampled every
``SPACING`` mm, ends included) to its surface; ``margin``: closer than diameter/2 + clearance to
some obstacle, ``contact``: closer than diameter/2. Forces by :mod:`needle_ompl.force` on the
executed segments (in the tissue each crosses): peak f_perp over every intermediate shape
(bottleneck), insertion force, shear depth against the model's f_shear (None without one or if
it never shears).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import force
from ..geometry import arc_points
from ..jit import numba
from ..path import NeedlePath
from ..planners.rgrrt_tree import backward_arc
from ..problem import NeedleProblem
from .sensing import angle_between

SPACING = 0.25
"""mm between the centreline samples of the clearance check."""


def point_at(path: NeedlePath, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and tangent at arc length s of a path."""
    bounds = path.boundaries
    j = int(np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, path.n_segments - 1))
    p, R = path.frames()[j]
    P, T = arc_points(p, R, float(path.curvature[j]), float(path.bend_angle[j]), np.array([s - bounds[j]]))
    return P[0], T[0]


@numba.njit(cache=True)
def centreline_points(kappa, phi, length, p0, R0, spacing):
    """Centreline points (m, 3) every <= ``spacing`` mm of every segment, joins and the tip
    included: the points of :meth:`needle_ompl.path.NeedlePath.sample`, compiled (an executed
    shaft has hundreds of short segments)."""
    total = 0
    for j in range(length.size):
        total += max(1, math.ceil(length[j] / spacing))
    out = np.empty((total + 1, 3))
    p, R = p0.copy(), R0.copy()
    m = 0
    for j in range(length.size):
        count = max(1, math.ceil(length[j] / spacing))
        for i in range(count):
            q, _ = backward_arc(p, R, kappa[j], phi[j], -length[j] * i / count)
            out[m, 0], out[m, 1], out[m, 2] = q[0], q[1], q[2]
            m += 1
        p, R = backward_arc(p, R, kappa[j], phi[j], -length[j])
    out[m, 0], out[m, 1], out[m, 2] = p[0], p[1], p[2]
    return out


def outcome(problem: NeedleProblem, path: NeedlePath, shear: bool = True
            ) -> tuple[NeedlePath, dict[str, Any]]:
    """The executed path (ended where the controller stopped it) and its measurements; without
    ``shear`` the shear depth (the costliest of them) is left None."""
    scene = problem.scene
    if path.n_segments:
        tip, tangent = point_at(path, path.total_length)
    else:
        tip, tangent = path.start_position, path.start_rotation[:, 2]
    pts = centreline_points(path.curvature, path.bend_angle, path.length, path.start_position,
                            path.start_rotation, SPACING)
    clear = [float(ob.clearance(pts).min()) for ob in scene.obstacles]
    least = min(clear, default=math.inf)
    model = scene.force_model
    forced = path if problem.tissue is None else problem.tissue.split(path)
    k, ell, tis = forced.curvature, forced.length, forced.tissue
    needle = scene.needle
    out = {
        "target_error": float(np.linalg.norm(tip - scene.target)),
        "target_angle": None if scene.target_direction is None
        else angle_between(tangent / np.linalg.norm(tangent), scene.target_direction),
        "length": path.total_length,
        "clearance": clear,
        "min_clearance": least if math.isfinite(least) else None,
        "margin": bool(least < needle.tube_radius),
        "contact": bool(least < needle.diameter / 2.0),
        "peak_force": force.bottleneck_cost(k, ell, model, tis),
        "insertion_force": force.insertion_force(k, ell, model, tis),
        "shear_depth": None if model.f_shear is None or not shear
        else force.shear_depth(k, ell, model, model.f_shear, tis),
        "max_curvature": float(path.curvature.max()) if path.n_segments else 0.0,
    }
    return path, out


