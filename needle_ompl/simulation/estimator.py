"""The controller's state estimate with its own uncertainty: an error-state extended Kalman
filter over the needle's kinematics (:class:`TipFilter`).

Nominal state: the tip frame (p, R), the curvature factor f and the bevel offset phi_o of the
arc being executed (the needle lands at the commanded bevel angle plus an error, held until
the next rotation, :mod:`.needle`). A commanded step (kappa, phi, l) moves the nominal frame by
the arc of curvature kappa f at bevel angle phi + phi_o (:func:`.arcs.arc_apply`).

Error state x = (dp, da, df, dphi) (8): the true tip is p + dp, its frame exp([da]) R (da a
small world rotation), its factor f + df, its bevel offset phi_o + dphi. Per step,
x' = F x + G e with F the first-order propagation (a rigid error moves the arc rigidly:
dp' = dp - [p' - p]x da, da' = da; df and dphi move the arc end by the finite differences of
the arc in f and phi) and e the per-millimetre curvature noise, e ~ N(0, kappa_noise^2) held
over a millimetre, which bends the step like df does: as white noise its variance per step of
l mm is kappa_noise^2 (1 mm / l), which gives one millimetre its variance. A rotation (a
commanded bevel angle other than the last) redraws dphi: its mean 0, its variance phi_sd^2, no
correlation. Reading: position p + dp + N(0, sd^2 I) and tangent across the frame
(x and y components of R) with sd / BASELINE (:mod:`.sensing`); the update is injected into the
nominal state (the error's mean returns to 0), f clipped to FACTOR_RANGE.

The filter starts at the insertion pose (known: no position or direction error), f = 1 with
variance kappa_sd^2. :meth:`TipFilter.miss` gives the predicted miss of a chain of arcs at the
target and its covariance from the estimate's.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import numba
from ..planners.rgrrt_tree import backward_arc
from .arcs import same_angle
from .correction import chain_end
from .needle import Uncertainty
from .sensing import BASELINE, FACTOR_RANGE

FLOOR_SD = 1e-3
"""mm: smallest sensor sd the filter uses (a noise-free sensor would make the update's
covariance singular); a needle told to be noise-free has no factor or bevel uncertainty."""
_H = 1e-6
"""Finite-difference step (relative factor; rad)."""


@numba.njit(cache=True)
def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@numba.njit(cache=True)
def rotation(v: np.ndarray) -> np.ndarray:
    """exp([v]) (Rodrigues)."""
    theta = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if theta < 1e-15:
        return np.eye(3)
    K = skew(v / theta)
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


@numba.njit(cache=True)
def vee(M: np.ndarray) -> np.ndarray:
    """The small rotation of a nearly identity matrix M = exp([v])."""
    return 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])


@numba.njit(cache=True)
def arc_sensitivity(p, R, kappa, phi, length, factor):
    """The frame after the arc (kappa factor, phi, length) from (p, R), and d(end position, end
    rotation)/d(factor, phi) (6, 2), the rotation as a small world rotation."""
    p1, R1 = backward_arc(p, R, kappa * factor, phi, -length)
    out = np.zeros((6, 2))
    for c in range(2):
        f, a = (factor + _H, phi) if c == 0 else (factor, phi + _H)
        q, Q = backward_arc(p, R, kappa * f, a, -length)
        out[:3, c] = (q - p1) / _H
        out[3:, c] = vee(Q @ R1.T) / _H
    return p1, R1, out


@numba.njit(cache=True)
def _step(p, R, P, factor, phi_offset, kappa, phi, length, q, y, t, Rm):
    """One predict (the step) and update (its reading y, t) of the filter (module docstring);
    the new (p, R, P, factor change, bevel offset change)."""
    p1, R1, S = arc_sensitivity(p, R, kappa, phi + phi_offset, length, factor)
    F = np.eye(8)
    F[:3, 3:6] = -skew(p1 - p)
    F[:6, 6:8] = S
    G = S[:, 0].copy()
    P = F @ P @ F.T
    for i in range(6):
        for j in range(6):
            P[i, j] += G[i] * G[j] * q / length
    H = np.zeros((5, 8))
    H[0, 0] = H[1, 1] = H[2, 2] = 1.0
    H[3, 3:6] = R1[:, 1]
    H[4, 3:6] = -R1[:, 0]
    r = np.empty(5)
    r[:3] = y - p1
    r[3] = t[0] * R1[0, 0] + t[1] * R1[1, 0] + t[2] * R1[2, 0]
    r[4] = t[0] * R1[0, 1] + t[1] * R1[1, 1] + t[2] * R1[2, 1]
    PHt = P @ H.T
    K = np.linalg.solve(H @ PHt + Rm, PHt.T).T
    dx = K @ r
    IKH = np.eye(8) - K @ H
    P = IKH @ P @ IKH.T + K @ Rm @ K.T
    return p1 + dx[:3], rotation(dx[3:6]) @ R1, P, dx[6], dx[7]


class TipFilter:
    """The error-state Kalman filter of the module docstring, from the insertion pose (p0, R0)
    under the noise ``u``."""

    def __init__(self, p0: np.ndarray, R0: np.ndarray, u: Uncertainty) -> None:
        self.p, self.R = p0.copy(), R0.copy()
        self.factor = 1.0
        self.phi_offset = 0.0
        self.phi_cmd = 0.0
        self.P = np.zeros((8, 8))
        self.P[6, 6] = u.kappa_sd**2
        self.q = u.kappa_noise**2
        self.phi_var = u.phi_sd**2
        sd = max(u.sensor_sd, FLOOR_SD)
        self.Rm = np.diag([sd**2] * 3 + [(sd / BASELINE) ** 2] * 2)

    def observe(self, kappa: float, phi: float, length: float, position: np.ndarray,
                tangent: np.ndarray) -> None:
        """The commanded step (kappa, phi, length) and the reading after it (position mm, unit
        tangent, scene frame)."""
        if length <= 0.0:
            return
        if not same_angle(phi, self.phi_cmd):
            self.phi_cmd, self.phi_offset = phi, 0.0
            self.P[7, :] = 0.0
            self.P[:, 7] = 0.0
            self.P[7, 7] = self.phi_var
        self.p, self.R, self.P, df, dphi = _step(self.p, self.R, self.P, self.factor, self.phi_offset, kappa,
                                                 phi, length, self.q, np.asarray(position, float),
                                                 np.asarray(tangent, float), self.Rm)
        self.factor = float(np.clip(self.factor + df, *FACTOR_RANGE))
        self.phi_offset += float(dphi)

    def assume(self, p: np.ndarray, R: np.ndarray, factor: float, phi_offset: float) -> None:
        """Take a known state (tip frame, factor, bevel offset) as the estimate, with no
        uncertainty left (what perfect readings would give: the references and bounds of
        ``scripts/bench_estimator.py``)."""
        self.p, self.R, self.factor, self.phi_offset = p.copy(), R.copy(), factor, phi_offset
        self.P = np.eye(8) * 1e-14

    @property
    def factor_sd(self) -> float:
        return math.sqrt(self.P[6, 6])

    def miss(self, b: np.ndarray, ell: np.ndarray, current: int, target: np.ndarray):
        """The predicted miss of the chain of pieces (bend vectors ``b`` (m, 2) in the frame at
        each piece's start, lengths ``ell``; :mod:`.correction`) from the estimated tip at
        ``target``: its offset (2,) across the end tangent (end frame x, y), that offset's
        covariance (2, 2) from the estimate's, and the end frame. The first ``current`` pieces
        continue the arc being executed (its bevel offset phi_o bends them); the others start
        with a rotation of their own (a fresh bevel error, not the estimate's)."""
        b = _turned(b, current, self.phi_offset)
        end, Re, _ = chain_end(self.p, self.R, b, ell)
        axes = Re[:, :2].T
        m = axes @ (end - target)
        J = np.zeros((2, 8))
        J[:, :3] = axes
        J[:, 3:6] = -axes @ skew(end - self.p)
        scaled = chain_end(self.p, self.R, b * (1.0 + _H / self.factor), ell)[0]
        J[:, 6] = axes @ (scaled - end) / _H
        if current:
            turned = chain_end(self.p, self.R, _turned(b, current, _H), ell)[0]
            J[:, 7] = axes @ (turned - end) / _H
        return m, J @ self.P @ J.T, (end, Re)


def _turned(b: np.ndarray, count: int, angle: float) -> np.ndarray:
    """Bend vectors with the first ``count`` turned by ``angle`` (rad)."""
    if count == 0 or angle == 0.0:
        return b
    c, s = math.cos(angle), math.sin(angle)
    out = b.copy()
    out[:count] = b[:count] @ np.array([[c, s], [-s, c]])
    return out
