"""What the controller predicts, for ``NeedleStatus`` and ``PlannedPath`` (:mod:`.payloads`).

From the estimate (tip frame and curvature factor) the rest of the plan runs as commanded
(:meth:`needle_ompl.simulation.controller.Controller.remaining_arcs`): its end against the target
is the predicted target error; the commanded prefix (x the factor) joined with it is the
predicted insertion, whose bottleneck (:func:`needle_ompl.force.bottleneck_cost`, in the tissue
the controller assumed along the prefix and the plan's model beyond) is the predicted peak
f_perp, and the shear model's probability at that peak the predicted P(damage).
"""

from __future__ import annotations

import numpy as np

from .. import force
from ..simulation.arcs import arc_apply
from ..simulation.controller import Controller
from ..simulation.outcome import centreline_points
from . import devices
from .messages import Attribute, PolyData

PATH_SPACING = 1.0
"""mm between the points of ``PlannedPath``."""


class Predictor:
    """:meth:`status` of one controller. The predicted insertion (commanded prefix x factor, then
    the rest of the plan) is the same shape after every step that keeps the plan, so its peak is
    computed again at each replan (with the factor estimated then) and when the insertion is
    extended past the plan; between replans the filter's factor moves only a little after each
    reading (a bottleneck costs about 1 ms, a step's budget)."""

    def __init__(self, ctl: Controller) -> None:
        self.ctl = ctl
        self._key: tuple | None = None
        self._peak = 0.0

    def status(self) -> dict[str, float | None]:
        """``target_error`` (mm), ``peak_force`` (mN/mm), ``p_damage`` (None without a shear model)."""
        ctl = self.ctl
        rest = ctl.remaining_arcs()
        p, R = ctl.pb, ctl.Rb
        for k, phi, ell in rest:
            p, R = arc_apply(p, R, k, phi, ell)
        key = (len(ctl.replans), ctl.extended, len(rest) == 0)
        if key != self._key:
            self._key, self._peak = key, self._predicted_peak(rest)
        model = ctl.scene.force_model
        damage = None
        if model.f_shear is not None and model.f_shear_log_sd:
            from ..fitting.shear_probability import p_damage

            damage = float(p_damage(max(self._peak, 1e-300), model.f_shear, model.f_shear_log_sd))
        return {"target_error": float(np.linalg.norm(p - ctl.target)), "peak_force": self._peak,
                "p_damage": damage}

    def _predicted_peak(self, rest: list[tuple[float, float, float]]) -> float:
        ctl = self.ctl
        kp, lp, mr, mn, fc = ctl.prefix.arrays(ctl.factor)
        k = np.concatenate([kp, [a[0] for a in rest]])
        ell = np.concatenate([lp, [a[2] for a in rest]])
        model = ctl.scene.force_model
        tissue = None
        if ctl.problem.tissue is not None:
            n = len(rest)
            tissue = force.Tissue(np.concatenate([mr, np.full(n, model.mu_rot)]),
                                  np.concatenate([mn, np.full(n, model.mu_norot)]),
                                  np.concatenate([fc, np.full(n, model.f_c)]))
        return float(force.bottleneck_cost(k, ell, model, tissue)) if ell.size else 0.0


def remaining_polydata(ctl: Controller) -> PolyData | None:
    """``PlannedPath``: the rest of the plan from the estimate, RAS mm, a point every
    PATH_SPACING mm with the point scalar ``Depth`` (insertion depth, mm); None when nothing is
    left."""
    rest = [a for a in ctl.remaining_arcs() if a[2] > 1e-9]
    if not rest:
        return None
    k, phi, ell = (np.array(c, float) for c in zip(*rest, strict=True))
    pts = centreline_points(k, phi, ell, ctl.pb, ctl.Rb, PATH_SPACING)
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    depth = ctl.depth + np.concatenate([[0.0], np.cumsum(steps)])
    return PolyData(devices.PLANNED_PATH, pts, lines=[tuple(range(len(pts)))],
                    attributes=[Attribute("Depth", depth)])
