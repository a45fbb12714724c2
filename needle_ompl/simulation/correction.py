"""Local correction of the rest of a plan: the smallest force-weighted change of its arcs that
brings the estimated tip back onto the target.

The rest of the plan, from the estimated tip frame, is cut into pieces of at most ``PIECE`` mm;
piece j bends by the vector b_j = kappa_j (cos phi_j, sin phi_j) in the frame at its start (a
continuing arc keeps phi, :func:`needle_ompl.geometry.arc_apply`). The chain's end must pass
through the target: its offset from the target across the end tangent vanishes (2 equations;
along the tangent the controller's stopping rule absorbs what is left, :mod:`.run`), and when
the scene fixes it, so does the end tangent's component across the arrival direction (2 more).
Gauss-Newton on the pieces' bend vectors with the minimum-norm step in the metric
sum_j l_j n_j^2 |db_j|^2, where n_j is the internal force the piece will carry at the end of
the insertion (the force model's dn/ds = -mu (f_c + kappa n) integrated from the chain's end,
with the pieces' current curvatures: :func:`needle_ompl.force.proximal_force_scalar`), so the
step puts its curvature where the shaft is least loaded, late in the insertion. A piece whose
|b| would pass its limit is held at it: the reachable curvature, and with a bottleneck cap C
the curvature at which the piece's f_perp = kappa n at its proximal end would reach C (the
loads are recomputed every step; the caller tries rising caps, so a correction first tries to
stay within the plan's own bottleneck).
The correction is accepted when the end meets the target within ``TOLERANCE`` (and the
direction within the target cone) after at most ``ITERATIONS`` steps; the caller checks it for
collisions and costs it. The same solve rejoins the plan instead of ending at the target: the
chain is then the pieces up to a point of the plan ahead, whose position and tangent stand in
for the target and the arrival direction, and the rest of the plan's load there is the chain's
end load (the caller's fallback when the correction to the target passes an obstacle).
"""

from __future__ import annotations

import math

import numpy as np

from ..force import proximal_force_scalar
from ..jit import numba
from ..planners.rgrrt_tree import backward_arc
from .arcs import Arc, arc_apply, bend_direction

PIECE = 10.0
"""mm: longest piece of the corrected rest of the plan."""
ITERATIONS = 4
"""Gauss-Newton steps at most."""
TOLERANCE = 0.01
"""mm: the corrected chain's end passes this close to the target (across its tangent)."""
_DB = 1e-6
"""1/mm: finite-difference step on a bend vector component."""


def pieces(arcs: list[Arc], first_left: float, phi_now: float, started: bool, R: np.ndarray,
           bevel) -> tuple[np.ndarray, np.ndarray]:
    """The rest of the plan as (bend vectors (m, 2), lengths (m,)) from frame R: arc 0 has
    ``first_left`` mm left and, when ``started``, bevel angle ``phi_now``; ``bevel(bend, R)``
    gives an arc's bevel angle in the frame at its start."""
    b, ell = [], []
    phi = phi_now
    for j, arc in enumerate(arcs):
        length = first_left if j == 0 else arc.length
        if (j > 0 or not started) and arc.bend is not None and arc.kappa > 0.0:
            phi = bevel(arc.bend, R)
        count = max(1, math.ceil(length / PIECE - 1e-9))
        for _ in range(count):
            b.append((arc.kappa * math.cos(phi), arc.kappa * math.sin(phi)))
            ell.append(length / count)
        R = arc_apply(np.zeros(3), R, arc.kappa, phi, length)[1]
    return np.array(b).reshape(-1, 2), np.array(ell)


def chain_end(p: np.ndarray, R: np.ndarray, b: np.ndarray, ell: np.ndarray):
    """The frame after the pieces; also the frame at each piece's start."""
    starts = []
    for (bx, by), length in zip(b, ell, strict=True):
        starts.append((p, R))
        p, R = arc_apply(p, R, math.hypot(bx, by), math.atan2(by, bx), float(length))
    return p, R, starts


@numba.njit(cache=True)
def _residual(p, R, x, ell, target, target_R, fixed):
    """Residual of the chain of bend vectors x (2m,): the end's offset from the target across
    its tangent (end frame x, y), and with a fixed arrival direction the end tangent across the
    target frame."""
    for j in range(ell.size):
        bx, by = x[2 * j], x[2 * j + 1]
        p, R = backward_arc(p, R, math.hypot(bx, by), math.atan2(by, bx), -ell[j])
    r = np.empty(4 if fixed else 2)
    d0, d1, d2 = p[0] - target[0], p[1] - target[1], p[2] - target[2]
    r[0] = d0 * R[0, 0] + d1 * R[1, 0] + d2 * R[2, 0]
    r[1] = d0 * R[0, 1] + d1 * R[1, 1] + d2 * R[2, 1]
    if fixed:
        r[2] = R[0, 2] * target_R[0, 0] + R[1, 2] * target_R[1, 0] + R[2, 2] * target_R[2, 0]
        r[3] = R[0, 2] * target_R[0, 1] + R[1, 2] * target_R[1, 1] + R[2, 2] * target_R[2, 1]
    return r


@numba.njit(cache=True)
def _linearised(p, R, x, ell, target, target_R, fixed):
    """Residual and its finite-difference Jacobian in x."""
    r = _residual(p, R, x, ell, target, target_R, fixed)
    J = np.empty((r.size, x.size))
    xk = x.copy()
    for k in range(x.size):
        xk[k] = x[k] + _DB
        rk = _residual(p, R, xk, ell, target, target_R, fixed)
        xk[k] = x[k]
        for i in range(r.size):
            J[i, k] = (rk[i] - r[i]) / _DB
    return r, J


def loads(x: np.ndarray, ell: np.ndarray, n_end: float, mu: float, f_c: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """The internal force (mN) at each piece's proximal end and at its middle, integrated from
    n = ``n_end`` at the chain's end with the curvatures |x_j| (bend vectors (m, 2))."""
    kappa = np.hypot(x[:, 0], x[:, 1])
    proximal, middle = np.empty(ell.size), np.empty(ell.size)
    n = n_end
    for j in range(ell.size - 1, -1, -1):
        middle[j] = proximal_force_scalar(n, float(kappa[j]), float(ell[j]) / 2.0, mu, f_c)
        n = proximal[j] = proximal_force_scalar(n, float(kappa[j]), float(ell[j]), mu, f_c)
    return proximal, middle


def correct(p: np.ndarray, R: np.ndarray, b: np.ndarray, ell: np.ndarray, target: np.ndarray,
            target_R: np.ndarray | None, n_end: float, mu: float, f_c: float, reach: float, cone: float,
            cap: float = math.inf, slack: float = 0.0) -> tuple[np.ndarray, float, float] | None:
    """The best corrected bend vectors within ``reach`` and ``cap``, the end's offset from the
    target across its tangent (the caller accepts it within ``TOLERANCE``) and that offset
    before the correction, or None when no iterate meets the arrival cone (module docstring);
    ``target_R``: the arrival frame, None when the direction is free; ``n_end`` (mN) the load at
    the chain's end (the tip force F_p for a chain that ends at the tip, the rest of the plan's
    load where a chain rejoins it), ``mu``, ``f_c`` (mN/mm) the force model's. ``slack`` (<
    ``cone``): an arrival direction off by at most this is left as it is (the step aims the end
    tangent at the nearest direction within it, not at the arrival direction itself)."""
    if b.shape[0] == 0:
        return None
    x = b.ravel().copy()
    held = np.zeros(x.size, bool)
    fixed = target_R is not None
    frame = target_R if fixed else np.eye(3)
    best = None
    before = math.nan
    for _ in range(ITERATIONS + 1):
        r, J = _linearised(p, R, x, ell, target, frame, fixed)
        miss = float(np.linalg.norm(r[:2]))
        before = miss if math.isnan(before) else before
        met = not fixed or float(np.linalg.norm(r[2:])) <= cone
        if met and (best is None or miss < best[1]):
            best = (x.reshape(-1, 2).copy(), miss, before)
        if miss <= TOLERANCE and met:
            break
        if fixed and slack > 0.0:
            off = float(np.linalg.norm(r[2:]))
            r = r.copy()
            r[2:] *= max(0.0, 1.0 - slack / off) if off > 0.0 else 0.0
        _, middle = loads(x.reshape(-1, 2), ell, n_end, mu, f_c)
        wk = np.where(held, 0.0, np.repeat(1.0 / (ell * middle * middle), 2))
        A = (J * wk) @ J.T
        try:
            step = -wk * (J.T @ np.linalg.solve(A + 1e-12 * np.trace(A) * np.eye(r.size), r))
        except np.linalg.LinAlgError:  # every piece held: nothing left to move
            break
        x = x + step
        k2 = x.reshape(-1, 2)
        norm = np.linalg.norm(k2, axis=1)
        limit = np.minimum(reach, cap / loads(k2, ell, n_end, mu, f_c)[0])
        over = norm > limit
        if over.any():
            k2[over] *= (limit[over] / norm[over])[:, None]
            held |= np.repeat(over, 2)
    return best


def as_arcs(p: np.ndarray, R: np.ndarray, b: np.ndarray, ell: np.ndarray):
    """Corrected pieces as arcs with their world bend directions, and each one's start frame."""
    _, _, starts = chain_end(p, R, b, ell)
    out = []
    for (bx, by), length, (_, Rs) in zip(b, ell, starts, strict=True):
        k = math.hypot(bx, by)
        out.append(Arc(k, float(length), bend_direction(Rs, math.atan2(by, bx)) if k > 0.0 else None))
    return out, starts
