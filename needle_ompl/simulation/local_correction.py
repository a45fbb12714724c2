"""Local correction of the rest of the plan from the estimate (:class:`LocalCorrection`, the
controller's part that calls :func:`.correction.correct`): bottleneck caps tried in turn, the
corrected pieces checked against obstacles, and a rejoin of the plan ahead where the way to the
target is not free.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .arcs import Arc, bevel_angle
from .correction import TOLERANCE, as_arcs, chain_end, correct, loads, pieces
from .replanner import CONE, TARGET_CONE

CAPS = (1.0, 1.15, 1.3, 1.5, 2.0, 2.5, math.inf)
"""Local correction: bottleneck caps tried in turn, in units of the plan's own bottleneck; each
piece may bend at most cap / n (n: its load), so corrections move to where n is small. The
ladder is fine below 1.5 because a bottleneck-optimal plan may press its bottleneck along most
of its length (the risk plans of sphere 0 and 4: within 7 % of it over 82 % and 69 % of the
final shaft), so a correction of such a plan is a min-max problem whose answer lies just above
1; on sphere 0's risk plan (24 paired runs) the ladder (1, 1.5, 2.5, inf) executed a median
peak of 5.26 mN/mm, this one 5.18."""
CORRECTION_CLEARANCE = 0.5
"""Share of the needle's clearance a local correction must keep from obstacles (it stays close
to a plan that kept all of it; the tree replanner keeps all)."""
DIRECTION_SLACK = 0.5
"""With the filter: a correction leaves an arrival direction within this share of the target
cone as it is (straightening the tip costs force; the cone admits it)."""


class LocalCorrection:
    """The controller's local correction (:class:`.controller.Controller` inherits it). It reads
    the controller's state: the rest of the plan (``arcs``, ``left``, ``phi_cmd``, ``started``),
    ``problem``, ``scene``, ``replanner``, ``filter``, ``factor``, ``plan_cost``, ``target`` and
    ``aimed``."""

    def _local_correction(self, pe: np.ndarray, Re: np.ndarray, planned: tuple[np.ndarray, np.ndarray],
                          target: np.ndarray, caps: tuple[float, ...] = CAPS
                          ) -> tuple[list[Arc], bool] | None:
        """The rest of the plan corrected locally from the estimate, free of obstacles, and
        whether it meets the target (within TOLERANCE); a correction that does not is returned
        only if it at least halves the miss. Caps rise in turn (``caps``); at each, a correction
        to the target that passes an obstacle gives way to one that rejoins the plan ahead
        (:meth:`_rejoin`). ``planned``: the dead-reckoned frame the rest of the plan starts
        from. None: nothing usable."""
        b, ell = pieces(self.arcs, self.left, self.phi_cmd, self.started, Re, bevel_angle)
        arrival = None if self.problem.free_target_direction else self.problem.target_rotation
        partial = None
        tip = self.problem.params.F_p_norot
        for cap in caps:
            found = self._correct(pe, Re, b, ell, target, arrival, TARGET_CONE, cap, tip)
            if found is not None and found[1] <= TOLERANCE:
                arcs = self._free(pe, Re, found[0], ell)
                if arcs is None and np.array_equal(self.aimed, self.target):  # the plan still leads there
                    arcs = self._rejoin(pe, Re, b, ell, planned, cap)
                if arcs is not None:
                    return arcs, True
            elif found is not None and (partial is None or found[1] < partial[1]):
                partial = found
        if partial is None or partial[1] > 0.5 * partial[2]:
            return None
        arcs = self._free(pe, Re, partial[0], ell)
        return None if arcs is None else (arcs, False)

    def _correct(self, pe, Re, b, ell, target, arrival, cone: float, cap: float, n_end: float):
        """:func:`.correction.correct` with this run's reach, the non-rotating loads from
        ``n_end`` (mN) at the chain's end, and the cap (x the plan's bottleneck)."""
        P = self.problem.params
        reach = self.scene.needle.kappa_max * min(1.0, self.factor)
        slack = 0.0 if self.filter is None else DIRECTION_SLACK * math.sin(cone)
        return correct(pe, Re, b, ell, target, arrival, n_end, P.mu_norot, P.f_c, reach,
                       math.sin(cone), cap * self.plan_cost, slack)

    def _free(self, pe: np.ndarray, Re: np.ndarray, b: np.ndarray, ell: np.ndarray) -> list[Arc] | None:
        """The pieces as arcs if they keep CORRECTION_CLEARANCE of the clearance from obstacles."""
        arcs, frames = as_arcs(pe, Re, b, ell)
        radius = self.scene.needle.diameter / 2.0 + CORRECTION_CLEARANCE * self.scene.needle.clearance
        if all(self.replanner.arc_ok(q, Q, a.kappa, math.atan2(by, bx), a.length, radius)
               for a, (q, Q), (bx, by) in zip(arcs, frames, b, strict=True)):
            return arcs
        return None

    def _rejoin(self, pe: np.ndarray, Re: np.ndarray, b: np.ndarray, ell: np.ndarray,
                planned: tuple[np.ndarray, np.ndarray], cap: float) -> list[Arc] | None:
        """Pieces from the estimate that rejoin the plan (position across its tangent within
        TOLERANCE, tangent within the replanner's CONE) at the end of a piece, the farthest
        first (the most length to spread the bend over), then the rest of the plan as planned
        (its first piece shortened by how far along the plan the chain ends); None when no
        rejoin is free of obstacles within the cap."""
        p0, R0 = planned
        b0, _ = pieces(self.arcs, self.left, self.phi_cmd, self.started, R0, bevel_angle)
        plan_arcs, starts = as_arcs(p0, R0, b0, ell)
        P = self.problem.params
        rest_load = loads(b0, ell, P.F_p_norot, P.mu_norot, P.f_c)[0]
        for k in range(len(ell) - 1, 0, -1):
            q, Q = starts[k]
            found = self._correct(pe, Re, b[:k], ell[:k], q, Q, CONE, cap, float(rest_load[k]))
            if found is None or found[1] > TOLERANCE:
                continue
            arcs = self._free(pe, Re, found[0], ell[:k])
            if arcs is not None:
                end, _, _ = chain_end(pe, Re, found[0], ell[:k])
                ahead = float((end - q) @ Q[:, 2])  # along the plan: the rest starts that much on
                rest = plan_arcs[k:]
                return arcs + [dataclasses.replace(rest[0], length=rest[0].length - ahead)] + rest[1:]
        return None
