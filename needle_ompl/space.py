"""The OMPL control space of the backward needle search: state layout, arc controls, propagator.

State = CompoundStateSpace of
  [0] SE3 (weight 1): the tip frame at this point of the path (z = insertion direction);
  [1] RealVector(4) (weight 0): n_rot, n_norot (``force.UNSTARTED`` = -1 until the track meets
      a segment of its type), cost-to-come (bottleneck force so far, or length so far) and
      depth (arc length back from the target, mm).
Control = (kappa in [0, kappa_max], bend angle phi in [-pi, pi], length); OMPL's duration is the
arc length (mm), so a control re-applied k times in steps of l/k draws one arc of length l.

OMPL's start is the target pose with no track started; propagating runs the arc backward (toward
the base) and advances the force tracks by :func:`needle_ompl.force.edge_step` in O(1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import control as oc

from .force import UNSTARTED, edge_step
from .params import ForceParams

N_ROT, N_NOROT, COST, DEPTH = range(4)
PROPAGATION_STEP = 0.5
"""mm per OMPL propagation step (validity is checked at every step)."""
MAX_CONTROL_STEPS = 40
"""Longest single OMPL control: 40 x 0.5 mm = 20 mm."""


@dataclass
class Tracks:
    """The force tracks and bookkeeping carried in every state."""

    n_rot: float = UNSTARTED
    n_norot: float = UNSTARTED
    cost: float = 0.0
    depth: float = 0.0


def make_state_space(low: np.ndarray, high: np.ndarray) -> ob.CompoundStateSpace:
    """SE3 bounded by the workspace box, plus the weight-0 force/cost/depth part."""
    space = ob.CompoundStateSpace()
    se3 = ob.SE3StateSpace()
    b = ob.RealVectorBounds(3)
    for i in range(3):
        b.setLow(i, float(low[i]))
        b.setHigh(i, float(high[i]))
    se3.setBounds(b)
    rv = ob.RealVectorStateSpace(4)
    rb = ob.RealVectorBounds(4)
    # Sampler bounds only: samplers (EST draws uniform states and checks their validity) then
    # produce a fresh "nothing started, cost 0, depth 0" part. Propagated states carry any
    # value; validity is decided by the checker, never by these bounds.
    for i, (lo, hi) in enumerate([(UNSTARTED, 0.0), (UNSTARTED, 0.0), (0.0, 1e-9), (0.0, 1e-9)]):
        rb.setLow(i, lo)
        rb.setHigh(i, hi)
    rv.setBounds(rb)
    space.addSubspace(se3, 1.0)
    space.addSubspace(rv, 0.0)
    return space


def make_control_space(space: ob.StateSpace, kappa_max: float, max_length: float) -> oc.ControlSpace:
    """(kappa, phi, length) controls."""
    cspace = oc.RealVectorControlSpace(space, 3)
    cb = ob.RealVectorBounds(3)
    cb.setLow(0, 0.0)
    cb.setHigh(0, kappa_max)
    cb.setLow(1, -math.pi)
    cb.setHigh(1, math.pi)
    cb.setLow(2, PROPAGATION_STEP)
    cb.setHigh(2, max(max_length, PROPAGATION_STEP * 2))
    cspace.setBounds(cb)
    return cspace


# -------------------------------------------------------------------------------------------
# quaternion <-> rotation (OMPL order x, y, z, w)


def quat_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return float(x / n), float(y / n), float(z / n), float(w / n)


def read_state(state) -> tuple[np.ndarray, np.ndarray, Tracks]:
    """(position, rotation, tracks) copied out of an OMPL state."""
    se3, rv = state[0], state[1]
    q = se3.rotation()
    return (np.array([se3.getX(), se3.getY(), se3.getZ()]), quat_to_matrix(q.x, q.y, q.z, q.w),
            Tracks(rv[0], rv[1], rv[2], rv[3]))


def write_state(state, p: np.ndarray, R: np.ndarray, t: Tracks) -> None:
    """Fill every component of an OMPL state."""
    se3, rv = state[0], state[1]
    se3.setXYZ(float(p[0]), float(p[1]), float(p[2]))
    q = se3.rotation()
    q.x, q.y, q.z, q.w = matrix_to_quat(R)
    rv[0], rv[1], rv[2], rv[3] = float(t.n_rot), float(t.n_norot), float(t.cost), float(t.depth)


# -------------------------------------------------------------------------------------------
# backward propagation in scalar math (called by OMPL once per step)


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _qrot(q, v):
    x, y, z, w = q
    vx, vy, vz = v
    tx = 2 * (y * vz - z * vy)
    ty = 2 * (z * vx - x * vz)
    tz = 2 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def arc_quat(p, q, kappa: float, phi: float, ds: float):
    """Scalar twin of :func:`needle_ompl.geometry.arc_apply` on (position, quaternion)."""
    c, s = math.cos(phi), math.sin(phi)
    a = kappa * ds
    if abs(a) < 1e-9:
        dl = (c * kappa * ds * ds / 2, s * kappa * ds * ds / 2, ds)
        ql = (-s * a / 2, c * a / 2, 0.0, 1.0)
    else:
        u = (1.0 - math.cos(a)) / kappa
        dl = (u * c, u * s, math.sin(a) / kappa)
        h = math.sin(0.5 * a)
        ql = (-s * h, c * h, 0.0, math.cos(0.5 * a))
    d = _qrot(q, dl)
    q2 = _qmul(q, ql)
    n = math.sqrt(q2[0] ** 2 + q2[1] ** 2 + q2[2] ** 2 + q2[3] ** 2)
    return (p[0] + d[0], p[1] + d[1], p[2] + d[2]), (q2[0] / n, q2[1] / n, q2[2] / n, q2[3] / n)


def make_propagator(params: ForceParams, length_cost: bool, tissue=None):
    """A plain callable ``propagate(start, control, duration, result)`` for OMPL.

    Moves the tip frame ``duration`` mm backward along the arc (kappa, phi) and adds that piece
    as a proximal segment to the force tracks; cost-to-come is the bottleneck force, or the
    depth when ``length_cost``. With a :class:`~needle_ompl.tissue_field.TissueField` the
    piece takes the tissue at its midpoint (OMPL steps are one tissue piece long). Reads all
    of ``start`` before writing ``result`` (OMPL may pass the same object for both).
    """
    kmax, Fr, Fn = params.kappa_max, params.F_p_rot, params.F_p_norot
    mr0, mn0, fc0, single = params.mu_rot, params.mu_norot, params.f_c, params.is_single

    def propagate(start, control, duration, result):
        se3, rv = start[0], start[1]
        q = se3.rotation()
        p0 = (se3.getX(), se3.getY(), se3.getZ())
        q0 = (q.x, q.y, q.z, q.w)
        n_r, n_n, cost, depth = rv[0], rv[1], rv[2], rv[3]
        kappa, phi = min(max(control[0], 0.0), kmax), control[1]
        p1, q1 = arc_quat(p0, q0, kappa, phi, -duration)
        mr, mn, fc = mr0, mn0, fc0
        if tissue is not None:
            mid, _ = arc_quat(p0, q0, kappa, phi, -0.5 * duration)
            mr, mn, fc = (float(v) for v in tissue.values(np.array(mid))[0])
        n_r, n_n, force_cost = edge_step(n_r, n_n, cost if not length_cost else 0.0, kappa, duration,
                                         kmax, Fr, Fn, mr, mn, fc, single)
        se3o, rvo = result[0], result[1]
        se3o.setXYZ(p1[0], p1[1], p1[2])
        qo = se3o.rotation()
        qo.x, qo.y, qo.z, qo.w = q1
        rvo[0], rvo[1] = n_r, n_n
        rvo[2] = depth + duration if length_cost else force_cost
        rvo[3] = depth + duration

    return propagate
