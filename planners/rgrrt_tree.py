"""RG-RRT's tree in numpy arrays, and its numba kernels (nearest reachable node, backward arc).

Node i holds the tip frame (pos[i], rot[i]) at that point of the path, the force tracks
(n_rot, n_norot), its cost-to-come ``key`` (bottleneck force or length, the objective's),
``depth`` (arc length back from the target), ``parent`` (-1 for a root) and the control
(kappa, phi, l) of the forward segment from node i to its parent.

When the target may be reached from any direction, node 0 stands for that free pose: every
point is reachable from it along the straight line to the target, and a root with that
direction is planted (a new node at the target, parent -1) when it is chosen.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import numba


class Tree:
    """Growable arrays; node 0 is the root (the target pose)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.n = 0
        self._alloc(capacity)

    def _alloc(self, cap: int) -> None:
        old = self.__dict__.copy() if self.n else None
        self.pos = np.empty((cap, 3))
        self.rot = np.empty((cap, 3, 3))
        self.n_rot = np.empty(cap)
        self.n_norot = np.empty(cap)
        self.force = np.empty(cap)
        self.key = np.empty(cap)
        self.depth = np.empty(cap)
        self.parent = np.empty(cap, np.int64)
        self.ctrl = np.empty((cap, 3))
        if old:
            for name in ("pos", "rot", "n_rot", "n_norot", "force", "key", "depth", "parent", "ctrl"):
                getattr(self, name)[: self.n] = old[name][: self.n]

    def add(self, p, R, n_rot, n_norot, force, key, depth, parent, kappa, phi, ell) -> int:
        if self.n == self.pos.shape[0]:
            self._alloc(2 * self.n)
        i = self.n
        self.pos[i] = p
        self.rot[i] = R
        self.n_rot[i] = n_rot
        self.n_norot[i] = n_norot
        self.force[i] = force
        self.key[i] = key
        self.depth[i] = depth
        self.parent[i] = parent
        self.ctrl[i, 0] = kappa
        self.ctrl[i, 1] = phi
        self.ctrl[i, 2] = ell
        self.n = i + 1
        return i

    def branch(self, i: int) -> list[int]:
        """Node indices from its root to node i."""
        out = [i]
        while self.parent[out[-1]] >= 0:
            out.append(int(self.parent[out[-1]]))
        return out[::-1]


@numba.njit(cache=True)
def nearest_reachable(q, pos, rot, key, depth, n, key_max, kappa_max, depth_max, free_root, cone_axis,
                      cone_cos):
    """The node from which one backward arc with kappa <= kappa_max ends at q, shortest first.

    Node i is a candidate if key[i] <= key_max and depth[i] + arc length <= depth_max. In node
    coordinates (x, y, z) of q (z along the insertion direction), a backward arc needs z < 0;
    with r = hypot(x, y) and d^2 = r^2 + z^2 it has kappa = 2 r / d^2 and length
    d^2 atan2(r, -z) / r. Nodes farther (in a straight line) than the best length are skipped.
    With ``free_root``, node 0 reaches q by the straight line (kappa 0, length |q - pos[0]|)
    if its direction (pos[0] - q) / |q - pos[0]| makes at least ``cone_cos`` with ``cone_axis``
    (a cone of arrival directions; ``cone_cos`` -2 admits every direction).
    Returns (index or -1, kappa, phi, length).
    """
    best = math.inf
    bi = -1
    bk = 0.0
    bphi = 0.0
    first = 0
    if free_root:
        first = 1
        dx = q[0] - pos[0, 0]
        dy = q[1] - pos[0, 1]
        dz = q[2] - pos[0, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        along = -(dx * cone_axis[0] + dy * cone_axis[1] + dz * cone_axis[2])
        inside = length > 0.0 and along >= cone_cos * length
        if inside and length <= depth_max:
            best = length
            bi = 0
    for i in range(first, n):
        if key[i] > key_max:
            continue
        dx = q[0] - pos[i, 0]
        dy = q[1] - pos[i, 1]
        dz = q[2] - pos[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= best * best:
            continue
        zl = -(dx * rot[i, 0, 2] + dy * rot[i, 1, 2] + dz * rot[i, 2, 2])
        if zl <= 0.0:
            continue
        xl = dx * rot[i, 0, 0] + dy * rot[i, 1, 0] + dz * rot[i, 2, 0]
        yl = dx * rot[i, 0, 1] + dy * rot[i, 1, 1] + dz * rot[i, 2, 1]
        r = math.sqrt(xl * xl + yl * yl)
        kappa = 2.0 * r / d2
        if kappa > kappa_max:
            continue
        length = zl if r < 1e-12 else d2 * math.atan2(r, zl) / r
        if length < best and depth[i] + length <= depth_max:
            best = length
            bi = i
            bk = kappa
            bphi = math.atan2(yl, xl) if r > 0.0 else 0.0
    return bi, bk, bphi, best


@numba.njit(cache=True)
def arc_back_into(p, R, kappa, phi, u, out_p, out_R):
    """(out_p, out_R) = the frame at signed arc length u along the arc (kappa, phi) from (p, R):
    out_p = p + R (lat cos phi, lat sin phi, ax) with lat = (1 - cos a) / kappa, ax = sin a / kappa
    (kappa u^2 / 2 and u when |a| < 1e-9), a = kappa u, and out_R = R Rot(b, a) about the binormal
    b = (-sin phi, cos phi, 0). Scalar arithmetic only: no temporaries, no BLAS."""
    c, s = math.cos(phi), math.sin(phi)
    a = kappa * u
    if abs(a) < 1e-9:
        lat = kappa * u * u / 2.0
        ax = u
    else:
        lat = (1.0 - math.cos(a)) / kappa
        ax = math.sin(a) / kappa
    dx, dy, dz = lat * c, lat * s, ax
    for i in range(3):
        out_p[i] = p[i] + R[i, 0] * dx + R[i, 1] * dy + R[i, 2] * dz
    turn_into(R, -s, c, math.cos(a), math.sin(a), out_R)


@numba.njit(cache=True)
def turn_into(R, x, y, c, s, out):
    """out = R Rot((x, y, 0), angle) with c, s its cosine and sine: the frame turned about the
    unit axis (x, y, 0) of its own xy plane (Rodrigues, scalar arithmetic)."""
    C = 1.0 - c
    L00, L01, L02 = c + x * x * C, x * y * C, y * s
    L10, L11, L12 = x * y * C, c + y * y * C, -x * s
    L20, L21, L22 = -y * s, x * s, c
    for i in range(3):
        r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
        out[i, 0] = r0 * L00 + r1 * L10 + r2 * L20
        out[i, 1] = r0 * L01 + r1 * L11 + r2 * L21
        out[i, 2] = r0 * L02 + r1 * L12 + r2 * L22


@numba.njit(cache=True)
def backward_arc(p, R, kappa, phi, ell):
    """Frame after running the arc (kappa, phi) a distance ell toward the base (length -ell): the
    frame :func:`arc_back_into` gives at u = -ell, in numpy's matrix products (their round-off is
    the search's: plans stay bit-identical across releases)."""
    c = math.cos(phi)
    s = math.sin(phi)
    a = -kappa * ell
    if abs(a) < 1e-9:
        lat = kappa * ell * ell / 2.0
        ax = -ell
    else:
        lat = (1.0 - math.cos(a)) / kappa
        ax = math.sin(a) / kappa
    dl = np.array([lat * c, lat * s, ax])
    p2 = p + R @ dl
    # rotation by a about the local binormal b = (-s, c, 0)
    bx, by = -s, c
    ca, sa = math.cos(a), math.sin(a)
    C = 1.0 - ca
    Rl = np.array([
        [ca + bx * bx * C, bx * by * C, by * sa],
        [by * bx * C, ca + by * by * C, -bx * sa],
        [-by * sa, bx * sa, ca],
    ])
    return p2, R @ Rl
