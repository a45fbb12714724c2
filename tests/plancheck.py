"""Independent validation of plan files: geometry rebuilt by RK4 integration of the Frenet
equations, analytic sphere distances, numerical curvature, and the force model's cost."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needle_ompl import force
from needle_ompl.params import from_dict as params_from_dict


def rk4_centreline(plan: dict, h: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Integrate p' = t, t' = kappa b, b' = -kappa t per segment (b: bend direction), with the
    frame (x, y) carried along unrotated about t. Returns points and the final tangent."""
    start = plan["start"]
    R = np.array(start["rotation"], float)
    p = np.array(start["position"], float)
    x, t = R[:, 0].copy(), R[:, 2].copy()
    pts = [p.copy()]
    for seg in plan["segments"]:
        k, phi, ell = seg["curvature"], seg["bend_angle"], seg["length"]
        y = np.cross(t, x)
        b = math.cos(phi) * x + math.sin(phi) * y
        n = max(1, int(math.ceil(ell / h)))
        dh = ell / n

        def f(state, k=k):
            _, tt, bb, xx = state
            # xx is transported: x' = -(x . t') t = -k (x . b) t
            return np.array([tt, k * bb, -k * tt, -k * np.dot(xx, bb) * tt])

        state = np.array([p, t, b, x])
        for _ in range(n):
            k1 = f(state)
            k2 = f(state + dh / 2 * k1)
            k3 = f(state + dh / 2 * k2)
            k4 = f(state + dh * k3)
            state = state + dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            pts.append(state[0].copy())
        p, t, b, x = state
        t /= np.linalg.norm(t)
        x -= np.dot(x, t) * t
        x /= np.linalg.norm(x)
    return np.array(pts), t


def check_plan(plan: dict, scene_dict: dict) -> None:
    """Assert the plan contract against a scene (its dict form): raises AssertionError."""
    assert plan["solved"] is True
    needle = scene_dict["needle"]
    r_tube = needle["diameter"] / 2 + needle["clearance"]
    insertion = np.array(scene_dict["insertion"]["position"], float)
    tol = scene_dict["insertion"].get("tolerance", 0.5)
    target = np.array(scene_dict["target"]["position"], float)
    tdir = scene_dict["target"].get("direction")  # absent: the needle may arrive from anywhere
    points = np.array(plan["points"], float)
    assert np.linalg.norm(points[0] - insertion) <= tol + 1e-9
    assert np.linalg.norm(points[-1] - target) <= 1e-6
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9
    dense, tangent = rk4_centreline(plan)
    assert np.linalg.norm(dense[0] - insertion) <= tol + 1e-9
    assert np.linalg.norm(dense[-1] - target) <= 1e-5, np.linalg.norm(dense[-1] - target)
    if tdir is not None:
        tdir = np.array(tdir, float) / np.linalg.norm(tdir)
        assert math.acos(min(1.0, float(np.dot(tangent, tdir)))) <= 1e-5
    if "direction" in scene_dict["insertion"]:  # the entry cone, at the integrated curve's start
        ndir = np.array(scene_dict["insertion"]["direction"], float)
        first = (dense[1] - dense[0]) / np.linalg.norm(dense[1] - dense[0])
        angle = math.acos(min(1.0, float(np.dot(first, ndir / np.linalg.norm(ndir)))))
        assert angle <= scene_dict["insertion"]["max_angle"] + 1e-3
    # the shipped points lie on the integrated curve
    d_to_dense = np.min(np.linalg.norm(points[:, None, :] - dense[None, ::4, :], axis=2), axis=1)
    assert d_to_dense.max() < 0.2
    for ob in scene_dict["obstacles"]:
        assert ob["type"] == "sphere"
        c, rad = np.array(ob["center"], float), ob["radius"]
        assert (np.linalg.norm(points - c, axis=1) - rad).min() >= r_tube - 1e-9
        assert (np.linalg.norm(dense - c, axis=1) - rad).min() >= r_tube - 0.01
    kmax = needle["kappa_max"]
    assert all(0 <= s["curvature"] <= kmax * (1 + 1e-9) for s in plan["segments"])
    # curvature estimated from the dense points (uniform steps inside segments)
    d2 = dense[2:] - 2 * dense[1:-1] + dense[:-2]
    est = np.linalg.norm(d2, axis=1) / 0.05**2
    assert np.percentile(est, 95) <= kmax * 1.05
    model = params_from_dict(plan["force_model"], "plan")
    k = np.array([s["curvature"] for s in plan["segments"]])
    ell = np.array([s["length"] for s in plan["segments"]])
    assert plan["max_force"] == pytest.approx(force.bottleneck_cost(k, ell, model), rel=1e-9)
    assert plan["length"] == pytest.approx(ell.sum(), rel=1e-12)
