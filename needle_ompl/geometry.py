"""Constant-curvature arcs in SE(3), the reachability test and the arc toward a point.

A frame is (p, R): position p (mm) and rotation R whose columns are the frame's x, y, z axes in
world coordinates; z is the insertion direction and x the bend reference. A control
(kappa, phi, l) bends the tip by a = kappa l in the plane at angle phi from x, with the frame
parallel-transported (no roll): in the local frame the tip moves by

    dp = ((1 - cos a)/kappa cos phi, (1 - cos a)/kappa sin phi, sin a / kappa)

and the frame turns by a about the binormal b = (-sin phi, cos phi, 0). The bend direction
stays at angle phi in the moving frame, so k arcs of length l/k compose to one arc of length l.
A negative length runs the same arc backward (used by the backward search).
"""

from __future__ import annotations

import math

import numpy as np


def arc_local(kappa: float, phi: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Local displacement and rotation of one arc (see the module docstring)."""
    c, s = math.cos(phi), math.sin(phi)
    a = kappa * length
    if abs(a) < 1e-9:
        # second-order series: exact to round-off for tiny bends
        dp = np.array([c * kappa * length**2 / 2.0, s * kappa * length**2 / 2.0, length])
    else:
        u = (1.0 - math.cos(a)) / kappa
        dp = np.array([u * c, u * s, math.sin(a) / kappa])
    return dp, axis_angle(np.array([-s, c, 0.0]), a)


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def arc_apply(p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The frame after one arc from (p, R)."""
    dp, Rl = arc_local(kappa, phi, length)
    return p + R @ dp, R @ Rl


def arc_points(p: np.ndarray, R: np.ndarray, kappa: float, phi: float, s: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Points (m, 3) and unit tangents (m, 3) of one arc at arc lengths ``s`` from (p, R)."""
    s = np.asarray(s, float)
    c, sn = math.cos(phi), math.sin(phi)
    a = kappa * s
    if kappa == 0.0:
        lat = np.zeros_like(s)
        ax = s
    else:
        lat = (1.0 - np.cos(a)) / kappa
        ax = np.sin(a) / kappa
    local = np.stack([lat * c, lat * sn, ax], axis=1)
    tang = np.stack([np.sin(a) * c, np.sin(a) * sn, np.cos(a)], axis=1)
    return p + local @ R.T, tang @ R.T


def frame_from_direction(direction: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """A rotation whose z axis is ``direction``; x is ``x_hint`` (default world x, or world y
    when the direction is near x) made orthogonal to z."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    if x_hint is None:
        x_hint = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.asarray(x_hint, float) - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("x_hint is parallel to the direction")
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def arc_to_point(p: np.ndarray, R: np.ndarray, q: np.ndarray, kappa_max: float,
                 backward: bool = False) -> tuple[float, float, float] | None:
    """The single arc from frame (p, R) whose end lies at point q, if one with
    kappa <= kappa_max exists and it turns less than half a circle.

    In local coordinates (x, y, z) of q with r = hypot(x, y) and d = |q - p|: the arc lies in
    the plane of z and q, kappa = 2 r / d^2, phi = atan2(y, x), and its length is
    d^2 atan2(r, z) / r (-> z as r -> 0). Forward arcs need z > 0; ``backward`` arcs (negative
    length, toward the base) need z < 0. Returns (kappa, phi, length) with length > 0.
    """
    v = R.T @ (np.asarray(q, float) - p)
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    if backward:
        z = -z
    if z <= 0.0:
        return None
    r = math.hypot(x, y)
    d2 = r * r + z * z
    kappa = 2.0 * r / d2
    if kappa > kappa_max:
        return None
    length = z if r < 1e-12 else d2 * math.atan2(r, z) / r
    return kappa, math.atan2(y, x) if r > 0.0 else 0.0, length


def arc_through(insertion: np.ndarray, target: np.ndarray, kappa: float, psi: float
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """The planar arc of curvature kappa from ``insertion`` through ``target``, bending in the
    plane at angle psi about the chord: (start rotation, tangent at the target, length)."""
    chord = target - insertion
    c = float(np.linalg.norm(chord))
    theta = math.asin(min(1.0, kappa * c / 2.0))
    Rc = frame_from_direction(chord)
    axis = Rc @ np.array([-math.sin(psi), math.cos(psi), 0.0])
    d0 = axis_angle(axis, -theta) @ (chord / c)
    R0 = frame_from_direction(d0, Rc[:, 0] * math.cos(psi) + Rc[:, 1] * math.sin(psi))
    length = c if kappa == 0.0 else 2.0 * theta / kappa
    _, R1 = arc_apply(insertion, R0, kappa, 0.0, length)
    return R0, R1[:, 2], length
