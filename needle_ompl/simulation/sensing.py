"""The tip sensor and the pose estimate the controller replans from.

Sensor: each reading is the true tip position plus N(0, sd^2) per axis, and the true tangent
tilted by N(0, (sd / BASELINE)^2) per perpendicular axis (an electromagnetic coil of length
BASELINE read at both ends would give this tangent error for this position error).

Curvature factor (:func:`fit_factor`): the needle bends f times what it is commanded, f
unknown. From the insertion pose (placed by the robot, known) the commanded arcs with
curvature f kappa predict every reading (:func:`trace`, the chain); one Gauss-Newton step per
replan on f (least squares over all readings so far, with a prior f ~ N(1, PRIOR_SD^2) so
that a short or straight insertion, which cannot tell, leaves f near 1) tracks it. The
controller then commands kappa / f to get kappa.

Tip frame (:func:`fit_tip`): the chain over the last ``WINDOW`` mm is fitted rigidly (weighted
Kabsch) to the readings along it, with the last reading's tangent entering as a point
BASELINE ahead of the tip, and with the chain itself as a prior of weight
lambda = (sensor sd / model sd)^2 per point: model sd is what the chain cannot know (curvature
noise and bevel errors bending the last WINDOW mm, :func:`model_sd`). With a true model the
estimate is the chain (every reading so far, through f); with a poor one it is the readings of
the window. The estimate's roll is the chain's, turned minimally onto the fitted tangent:
positions along a nearly straight shape cannot show roll, and a needle does not twist.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import numba
from ..planners.rgrrt_tree import backward_arc

BASELINE = 10.0
"""mm: tangent error sd = position sd / BASELINE; also the lever of the tangent in the fit."""
WINDOW = 20.0
"""mm of insertion whose readings the estimate uses."""
KNOWN_START_WEIGHT = 100.0
"""Weight of the insertion pose (placed by the robot, known) when it is inside the window."""
FACTOR_RANGE = (0.5, 1.5)
"""Bounds of the curvature-factor estimate."""
PRIOR_SD = 0.2
"""Prior sd of the curvature factor (relative)."""
MODEL_FLOOR = 0.02
"""mm: the chain's error with nothing unmodelled (see :func:`model_sd`)."""
RESOLUTION = 1e-4
"""mm: a factor step that moves no predicted reading by this much is none (float32 readings,
7.6e-6 mm at 100 mm, would otherwise move a noise-free fit)."""
_DF = 1e-3


def raw_reading(p: np.ndarray, R: np.ndarray, sd: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One noisy reading (position, unit tangent) of the true tip frame (p, R), from five
    standard normal draws ``z`` (:class:`SensorNoise`), in float64 as the sensor sees it."""
    if sd <= 0.0:
        return p.copy(), R[:, 2].copy()
    t = R[:, 2] + (sd / BASELINE) * (z[3] * R[:, 0] + z[4] * R[:, 1])
    return p + sd * z[:3], unit(t)


def unit(t: np.ndarray) -> np.ndarray:
    return t / math.sqrt(float(t @ t))


def as_received(p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A reading as the controller receives it: position and tangent in float32 (OpenIGTLink's
    TRANSFORM), the tangent renormalised in float64."""
    return p.astype(np.float32).astype(float), unit(t.astype(np.float32).astype(float))


def read_sensor(p: np.ndarray, R: np.ndarray, sd: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`raw_reading` as received (:func:`as_received`)."""
    return as_received(*raw_reading(p, R, sd, z))


class SensorNoise:
    """The sensor's standard normal draws, five per reading, taken from ``rng`` in blocks
    (the same numbers, in the same order, as five at a time)."""

    BLOCK = 256

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.block = np.empty((0, 5))
        self.used = 0

    def next(self) -> np.ndarray:
        if self.used == self.block.shape[0]:
            self.block, self.used = self.rng.standard_normal((self.BLOCK, 5)), 0
        self.used += 1
        return self.block[self.used - 1]


def kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation Q and translation c minimising sum_j w_j |Q A_j + c - B_j|^2."""
    w = w / w.sum()
    ca, cb = w @ A, w @ B
    H = ((A - ca) * w[:, None]).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    Q = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return Q, cb - Q @ ca


def turn_onto(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R turned by the smallest rotation that takes its z axis onto the unit vector t."""
    z = R[:, 2]
    axis = np.cross(z, t)
    s = float(np.linalg.norm(axis))
    c = float(z @ t)
    if s < 1e-15:
        return R.copy()
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    turn = np.eye(3) + s * K + (1.0 - c) * (K @ K)
    return turn @ R


def model_sd(kappa_max: float, kappa_noise: float, phi_sd: float) -> float:
    """mm: how far the chain may stray over WINDOW mm from what it cannot model: curvature
    off by kappa_max (kappa_noise + phi_sd) bends it by that x WINDOW^2 / 2; MODEL_FLOOR
    for the rest (the factor's own error)."""
    return MODEL_FLOOR + kappa_max * (kappa_noise + phi_sd) * WINDOW**2 / 2.0


def fit_tip(chain: np.ndarray, R_chain: np.ndarray, readings: list[tuple[np.ndarray, np.ndarray]],
            start_known: bool, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """The tip frame from the chain's positions over the window (m + 1, 3; tip last) with its
    tip frame ``R_chain``, and the readings at the same points; ``weight``: the chain's prior
    weight lambda. ``start_known``: the window starts at the insertion pose (exact)."""
    lever = BASELINE * R_chain[:, 2]
    A = np.vstack([chain, chain[-1] + lever])
    B = np.vstack([r[0] for r in readings] + [readings[-1][0] + BASELINE * readings[-1][1]])
    target = (B + weight * A) / (1.0 + weight)
    w = np.ones(A.shape[0])
    if start_known:
        w[0] = KNOWN_START_WEIGHT
    Q, c = kabsch(A, target, w)
    tangent = Q @ R_chain[:, 2]
    return Q @ chain[-1] + c, turn_onto(R_chain, tangent / np.linalg.norm(tangent))


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) between two unit vectors, accurate near zero."""
    return 2.0 * math.atan2(float(np.linalg.norm(a - b)), float(np.linalg.norm(a + b)))


@numba.njit(cache=True)
def trace(kappa, phi, length, factor, p0, R0):
    """The chain: tip positions (N, 3) after each of N arcs (kappa factor, phi, length) from
    (p0, R0), and the last tip frame."""
    out = np.empty((kappa.size, 3))
    p, R = p0.copy(), R0.copy()
    for j in range(kappa.size):
        p, R = backward_arc(p, R, kappa[j] * factor, phi[j], -length[j])
        out[j, 0], out[j, 1], out[j, 2] = p[0], p[1], p[2]
    return out, R


def fit_factor(factor: float, commanded: np.ndarray, readings: np.ndarray, p0: np.ndarray,
               R0: np.ndarray, sensor_sd: float) -> float:
    """One Gauss-Newton step on the curvature factor's posterior: ``commanded`` (N, 3) rows
    (kappa, phi, length) from the insertion pose (p0, R0), ``readings`` (N, 3) the sensed
    positions after each, with noise sd ``sensor_sd`` (mm)."""
    k, phi, ell = (np.ascontiguousarray(commanded[:, c]) for c in range(3))
    base = trace(k, phi, ell, factor, p0, R0)[0]
    J = (trace(k, phi, ell, factor + _DF, p0, R0)[0] - base).ravel() / _DF
    w = 1.0 / max(sensor_sd, 1e-3) ** 2
    prior = 1.0 / PRIOR_SD**2
    step = -(w * float(J @ (base - readings).ravel()) + prior * (factor - 1.0)) / (w * float(J @ J) + prior)
    if abs(step) * float(np.abs(J).max(initial=0.0)) < RESOLUTION:
        return factor
    return float(np.clip(factor + step, *FACTOR_RANGE))
