"""What an export carries of a plan: centreline points, their arc lengths and f_perp.

A plan file (``format: needle-ompl/plan``, ``solved: true``) stores its centreline as
``points`` = NeedlePath.sample(0.5).points: base to tip, at most 0.5 mm apart, segment joins
included. The export keeps exactly those points and pairs each with its arc length s from the
base (the matching Centreline.s) and the tissue normal force of the final needle shape,

    f_perp(s) = kappa(s) n(s),    dn/ds = -mu (f_c + kappa n),    n(L) = F_p,

from :func:`needle_ompl.force.profile` with the plan's ``force_model`` and, when the segments
carry it, their own tissue (a sample on a join takes the distal segment's curvature; a double
model uses the parameter set(s) in force at the end of insertion). The points are re-sampled
from the segments and must agree with the file's to :data:`POINT_TOLERANCE`; otherwise the
plan is inconsistent and rejected naming ``points``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import force, params
from ..errors import InputError
from ..path import PLAN_FORMAT, from_dict
from ..validate import mapping, number, require, vector
from ..viz.colours import read_plan

POINT_SPACING = 0.5
"""mm between the plan's points (``needle_ompl.driver.planning.POINT_SPACING``, not imported: OMPL)."""
POINT_TOLERANCE = 1e-6
"""mm: largest allowed distance between a file point and the re-sampled centreline."""


@dataclass(frozen=True, eq=False)
class PlanCentreline:
    """A plan ready to export, in the world frame (RAS for image scenes), mm and mN/mm.

    ``points`` (N, 3) are the plan file's points base to tip, ``s`` (N,) their arc lengths,
    ``f_perp`` (N,) the final shape's tissue normal force there; ``diameter`` is the needle's
    outer diameter (None when the plan names no needle).
    """

    source: str
    label: str
    points: np.ndarray
    s: np.ndarray
    f_perp: np.ndarray
    diameter: float | None

    @property
    def length(self) -> float:
        """Insertion length L (mm)."""
        return float(self.s[-1])

    def needle_radius(self) -> float:
        """diameter / 2 (mm); InputError naming ``needle.diameter`` when the plan has none."""
        if self.diameter is None:
            raise InputError(self.source, "needle.diameter", "missing (the needle model needs it)")
        return self.diameter / 2.0


def read(path: str | Path) -> PlanCentreline:
    """Read and check a plan file (missing, malformed, unsolved or inconsistent: InputError)."""
    return from_plan(read_plan(path), str(path))


def from_plan(plan: Mapping[str, Any], source: str) -> PlanCentreline:
    """Check a plan object and compute its exported fields; every problem names a field."""
    if plan.get("format") != PLAN_FORMAT:
        raise InputError(source, "format", f"expected {PLAN_FORMAT!r} (a plan file with points), "
                         f"got {plan.get('format')!r}")
    if plan.get("solved") is not True:
        raise InputError(source, "solved", "the plan holds no solution (the planner found none)")
    model = params.resolve(require(source, plan, "force_model"), f"{source}: force_model")
    path = from_dict(plan, source, kappa_max=model.kappa_max)
    points = _points(source, require(source, plan, "points"))
    cl = path.sample(POINT_SPACING)
    if cl.points.shape != points.shape:
        raise InputError(source, "points", f"{len(points)} points, but the segments sampled every "
                         f"{POINT_SPACING:g} mm give {len(cl.points)}")
    gap = np.linalg.norm(cl.points - points, axis=1)
    worst = int(np.argmax(gap))
    if not gap[worst] <= POINT_TOLERANCE:
        raise InputError(source, f"points[{worst}]", f"{gap[worst]:.3g} mm from the centreline of "
                         f"the segments (tolerance {POINT_TOLERANCE:g} mm)")
    prof = force.profile(path.curvature, path.length, model, s=cl.s, tissue=path.tissue)
    if not np.all(np.isfinite(prof.f_perp)):
        raise InputError(source, "segments", "f_perp overflows along this path (mu kappa L too large)")
    label = " ".join(str(plan.get("objective") or Path(source).name.split(".")[0]).split()) or "plan"
    return PlanCentreline(source, label, points, cl.s.copy(), prof.f_perp.copy(), _diameter(source, plan))


def _points(source: str, raw: Any) -> np.ndarray:
    if not isinstance(raw, list) or len(raw) < 2:
        raise InputError(source, "points", "expected a list of at least two [x, y, z] points (mm)")
    return np.array([vector(source, f"points[{i}]", p) for i, p in enumerate(raw)])


def _diameter(source: str, plan: Mapping[str, Any]) -> float | None:
    raw = plan.get("needle")
    if raw is None:
        return None
    needle = mapping(source, "needle", raw)
    if needle.get("diameter") is None:
        return None
    return number(source, "needle.diameter", needle["diameter"], minimum=0.0, strict=True)
