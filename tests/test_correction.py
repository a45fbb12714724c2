"""Local correction of the rest of a plan against independent computations: forward
propagation with the geometry module, the loads by the force model's tip-to-base integration
(:func:`needle_ompl.force.distal_forces`), and a constrained minimiser of the same weighted norm."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from needle_ompl.force import distal_forces
from needle_ompl.geometry import arc_apply
from needle_ompl.simulation.arcs import Arc, bevel_angle
from needle_ompl.simulation.correction import PIECE, TOLERANCE, as_arcs, correct, pieces

F_P, MU, F_C = 171.4, 0.248, 47.7


def _end(p, R, b, ell):
    for (bx, by), length in zip(b, ell, strict=True):
        p, R = arc_apply(p, R, math.hypot(bx, by), math.atan2(by, bx), float(length))
    return p, R


def _lateral(q, Q, target):
    """The target's offset from the end across the end tangent (independent of the kernel)."""
    d = q - target
    return np.array([d @ Q[:, 0], d @ Q[:, 1]])


def _proximal_loads(b, ell, n_end=F_P):
    """n (mN) at each piece's proximal end, by the force model's integration over the pieces."""
    return distal_forces(np.linalg.norm(b, axis=1), ell, n_end, MU, F_C)[:-1]


def _weights(b, ell):
    """The metric's weights l_j n_j^2 at the pieces' middles (each piece halved)."""
    kappa = np.repeat(np.linalg.norm(b, axis=1), 2)
    n = distal_forces(kappa, np.repeat(ell / 2.0, 2), F_P, MU, F_C)[1::2]
    return np.repeat(ell * n * n, 2)


def test_loads_grow_with_the_curvature_beyond_the_linear_friction():
    """dn/ds = -mu (f_c + kappa n): a bent chain carries more than F_p + mu f_c (distance to the
    tip), the more the more it bends."""
    ell = np.full(5, 10.0)
    straight = _proximal_loads(np.zeros((5, 2)), ell)
    assert np.allclose(straight, F_P + MU * F_C * np.cumsum(ell[::-1])[::-1])
    bent = _proximal_loads(np.tile([0.01, 0.0], (5, 1)), ell)
    assert np.all(bent > straight * (1 + 1e-3)) and bent[0] / straight[0] > bent[-1] / straight[-1]


def test_pieces_cut_the_plan_and_keep_its_end():
    p, R = np.zeros(3), np.eye(3)
    arcs = [Arc(0.004, 35.0, np.array([1.0, 0.0, 0.0])), Arc(0.015, 12.0, np.array([0.0, 1.0, 0.0]))]
    b, ell = pieces(arcs, 35.0, 0.0, False, R, bevel_angle)
    assert ell.max() <= PIECE + 1e-12 and ell.sum() == pytest.approx(47.0)
    q, Q = _end(p, R, b, ell)
    ref_p, ref_R = arc_apply(p, R, 0.004, 0.0, 35.0)
    phi2 = bevel_angle(np.array([0.0, 1.0, 0.0]), ref_R)
    ref_p, ref_R = arc_apply(ref_p, ref_R, 0.015, phi2, 12.0)
    assert np.allclose(q, ref_p, atol=1e-9) and np.allclose(Q, ref_R, atol=1e-9)


def test_correction_meets_the_target_with_the_least_force_weighted_change():
    p, R = np.zeros(3), np.eye(3)
    ell = np.full(4, 10.0)
    b = np.zeros((4, 2))
    target = np.array([0.8, -0.5, 39.95])
    found = correct(p, R, b, ell, target, None, F_P, MU, F_C, 0.02, 0.05)
    assert found is not None and found[1] <= TOLERANCE
    x, _, before = found
    assert before == pytest.approx(math.hypot(0.8, 0.5), rel=1e-3)
    q, Q = _end(p, R, x, ell)
    assert np.linalg.norm(_lateral(q, Q, target)) <= TOLERANCE  # checked with the geometry module
    # the same problem by SLSQP: minimise the weighted norm (the loads the correction carries)
    # subject to meeting the target
    w = _weights(x, ell)
    meets = {"type": "eq", "fun": lambda v: _lateral(*_end(p, R, v.reshape(-1, 2), ell), target)}
    meets = {"type": "eq", "fun": lambda v: _lateral(*_end(p, R, v.reshape(-1, 2), ell), target)}
    res = minimize(lambda v: float(w @ v**2), np.zeros(8), method="SLSQP", constraints=meets,
                   options={"ftol": 1e-14, "maxiter": 500})
    assert res.success
    assert np.allclose(x.ravel(), res.x, atol=2e-5)


def test_a_cap_keeps_every_piece_below_it_and_pushes_curvature_distally():
    p, R = np.zeros(3), np.eye(3)
    ell = np.full(6, 10.0)
    target = np.array([1.5, 0.0, 59.9])
    free = correct(p, R, np.zeros((6, 2)), ell, target, None, F_P, MU, F_C, 0.02, 0.05)
    peak_free = float(np.max(np.linalg.norm(free[0], axis=1) * _proximal_loads(free[0], ell)))
    cap = 0.9 * peak_free
    capped = correct(p, R, np.zeros((6, 2)), ell, target, None, F_P, MU, F_C, 0.02, 0.05, cap)
    assert capped is not None and capped[1] <= TOLERANCE
    # f_perp = kappa n at each piece's proximal end, n of the corrected chain itself
    assert np.all(np.linalg.norm(capped[0], axis=1) * _proximal_loads(capped[0], ell) <= cap * (1 + 1e-6))
    assert np.linalg.norm(capped[0][0]) < np.linalg.norm(free[0][0])
    # a cap no correction can keep leaves the target missed
    tight = correct(p, R, np.zeros((6, 2)), ell, target, None, F_P, MU, F_C, 0.02, 0.05, 0.3 * peak_free)
    assert tight[1] > TOLERANCE
    # as arcs, the pieces reproduce the same chain
    arcs, frames = as_arcs(p, R, capped[0], ell)
    q, Q = p, R
    for a, (fp, fR) in zip(arcs, frames, strict=True):
        assert np.allclose(fp, q) and np.allclose(fR, Q)
        phi = 0.0 if a.bend is None else bevel_angle(a.bend, Q)
        q, Q = arc_apply(q, Q, a.kappa, phi, a.length)
    assert np.linalg.norm(_lateral(q, Q, target)) <= TOLERANCE


def test_an_unreachable_target_gives_none():
    p, R = np.zeros(3), np.eye(3)
    found = correct(p, R, np.zeros((2, 2)), np.full(2, 10.0), np.array([15.0, 0.0, 12.0]), None,
                    F_P, MU, F_C, 0.02, 0.05)
    assert found is None or found[1] > TOLERANCE


def test_a_rejoin_meets_the_plan_ahead_and_loads_the_rest_of_the_plan():
    """Pieces up to a point of the plan ahead: the chain's end lies on it across its tangent with
    its tangent (geometry module), and a cap counts the load the plan beyond that point puts on
    each piece."""
    ell = np.full(3, 10.0)
    p, R = np.array([0.6, -0.2, 0.0]), np.eye(3)  # the tip, off a plan along z
    node, node_R = np.array([0.0, 0.0, 30.0]), np.eye(3)
    rest = distal_forces(np.full(3, 0.005), np.full(3, 10.0), F_P, MU, F_C)[0]  # 30 mm of plan bent
    free = correct(p, R, np.zeros((3, 2)), ell, node, node_R, rest, MU, F_C, 0.02, math.sin(0.01))
    assert free is not None and free[1] <= TOLERANCE
    q, Q = _end(p, R, free[0], ell)
    assert np.linalg.norm(_lateral(q, Q, node)) <= TOLERANCE
    assert math.acos(min(1.0, float(Q[:, 2] @ node_R[:, 2]))) <= 0.01

    def f_perp(b):
        return np.linalg.norm(b, axis=1) * _proximal_loads(b, ell, rest)

    cap = 0.95 * float(np.max(f_perp(free[0])))
    capped = correct(p, R, np.zeros((3, 2)), ell, node, node_R, rest, MU, F_C, 0.02, math.sin(0.01), cap)
    assert capped is not None and capped[1] <= TOLERANCE
    assert np.all(f_perp(capped[0]) <= cap * (1 + 1e-6))
    # the same cap without the rest of the plan allows more curvature than the loads permit
    short = correct(p, R, np.zeros((3, 2)), ell, node, node_R, F_P, MU, F_C, 0.02, math.sin(0.01), cap)
    assert np.max(f_perp(short[0])) > cap * (1 + 1e-6)
