"""Kernels of the replanner: a fan of first arcs from the tip, their connection to tree nodes,
and the cost of a completion over the whole insertion.

A completion from the sensed tip frame T is arc 1 (the fan: kappa_1, phi_1, l_1 from T, l_1 = 0
allowed) to a frame M, then arc 2, the single arc from M whose end lies at the position of a
tree node i (:func:`needle_ompl.geometry.arc_to_point`: kappa_2 = 2 r / d^2 in M's coordinates),
then node i's branch to the target. Arc 1 starts exactly at the tip's tangent; arc 2 meets node
i's tangent within a cone (its end tangent t_2 has t_2 . z_i >= cos(cone)), the one kink a
completion may have, placed where the next replan (2 mm on) replaces it. The target node of a
free-direction scene accepts any tangent.

Cost over the whole insertion (two-track rule): node i's tracks (n_rot, n_norot, bottleneck of
the part distal to it, which no prefix changes) run through arc 2 and arc 1 by
:func:`needle_ompl.force.edge_step`, then through every segment of the inserted prefix, tip to
base. The prefix is the same for every connection, so it is done once per replan
(:class:`PrefixEnvelope`): n is affine in the force at the tip, n_j = A_j n + B_j at the
proximal end of prefix segment j, so a track started at the tip adds
max_j kappa_j (A_j n + B_j), the upper envelope of lines in n (only the undominated ones kept);
a track not yet started starts at its F_p at the prefix's first segment of its type and adds a
constant. The length objective's cost is the inserted depth + l_1 + l_2 + the node's depth.
"""

from __future__ import annotations

import math

import numpy as np

from ..force import edge_step, proximal_force_scalar
from ..jit import numba


@numba.njit(cache=True)
def _track_lines(kappa, length, mu, f_c, typed, F_p):
    """One track through the prefix, tip first: lines (slope kappa_j A_j, intercept
    kappa_j B_j) of f_perp in the tip force, and the bottleneck if it starts in the prefix."""
    m = kappa.size
    slope = np.empty(m)
    icpt = np.empty(m)
    A, B = 1.0, 0.0
    start = -1.0
    peak = 0.0
    for j in range(m - 1, -1, -1):
        growth = proximal_force_scalar(1.0, kappa[j], length[j], mu[j], 0.0)
        B = proximal_force_scalar(B, kappa[j], length[j], mu[j], f_c[j])
        A *= growth
        slope[m - 1 - j] = kappa[j] * A
        icpt[m - 1 - j] = kappa[j] * B
        if start < 0.0 and typed[j]:
            start = F_p
            start = proximal_force_scalar(start, kappa[j], length[j], mu[j], f_c[j])
            peak = max(peak, kappa[j] * start)
        elif start >= 0.0:
            start = proximal_force_scalar(start, kappa[j], length[j], mu[j], f_c[j])
            peak = max(peak, kappa[j] * start)
    return slope, icpt, peak


def _undominated(slope: np.ndarray, icpt: np.ndarray) -> np.ndarray:
    """(k, 2) lines (slope, intercept) not below another for every n >= 0."""
    if slope.size == 0:
        return np.zeros((0, 2))
    order = np.lexsort((-icpt, -slope))
    keep, best = [], -np.inf
    for j in order:
        if icpt[j] > best:
            keep.append(j)
            best = icpt[j]
    return np.column_stack([slope[keep], icpt[keep]])


class PrefixEnvelope:
    """The inserted prefix as a function of the force tracks at the tip (module docstring)."""

    def __init__(self, kappa, length, mu_rot, mu_norot, f_c, params) -> None:
        from ..force import segment_types

        rot, norot = segment_types(kappa, params)
        s_r, b_r, self.unstarted_rot = _track_lines(kappa, length, mu_rot, f_c, rot, params.F_p_rot)
        self.rot = _undominated(s_r, b_r)
        if params.is_single:
            self.norot, self.unstarted_norot = np.zeros((0, 2)), 0.0
        else:
            s_n, b_n, self.unstarted_norot = _track_lines(kappa, length, mu_norot, f_c, norot,
                                                          params.F_p_norot)
            self.norot = _undominated(s_n, b_n)

    def arrays(self) -> tuple:
        return self.rot, self.norot, self.unstarted_rot, self.unstarted_norot


@numba.njit(cache=True)
def _envelope(lines, n):
    out = 0.0
    for h in range(lines.shape[0]):
        out = max(out, lines[h, 0] * n + lines[h, 1])
    return out


@numba.njit(cache=True)
def with_prefix(n_rot, n_norot, cost, rot, norot, unstarted_rot, unstarted_norot):
    """The whole-insertion bottleneck from the tracks at the tip (:class:`PrefixEnvelope`)."""
    c = max(cost, _envelope(rot, n_rot) if n_rot >= 0.0 else unstarted_rot)
    if norot.shape[0] > 0 or unstarted_norot > 0.0:
        c = max(c, _envelope(norot, n_norot) if n_norot >= 0.0 else unstarted_norot)
    return c


@numba.njit(cache=True)
def connections(fan_p, fan_R, fan_kappa, fan_len, pos, rot, n_rot, n_norot, force, depth, branch_k,
                n, free_node, cone_cos, target_cone_cos, inserted, depth_left, reach, kappa_max,
                F_p_rot, F_p_norot, mu_rot, mu_norot, f_c, single, length_cost, env_rot, env_norot,
                unstarted_rot, unstarted_norot):
    """Every admissible (fan pose, node) pair with its arc 2 and whole-insertion cost.

    Fan pose 0 is the tip. A pair qualifies if node i lies ahead of the tip and of fan pose f
    (local z > 0), its branch bends at most ``reach`` (the curvature the needle is believed to
    reach; ``branch_k``: the largest curvature from node i to the target), arc 2 has
    kappa <= reach, its end tangent meets node i's within the cone (``target_cone_cos``
    for node 0, none for ``free_node`` = 0), and l_1 + l_2 + depth[i] <= depth_left (``inserted``:
    the prefix's length, for the length cost). Uniform
    tissue on arcs 1 and 2 (the caller re-evaluates its best pairs in heterogeneous tissue).
    Returns (fan index, node index, kappa_2, phi_2, l_2, cost) arrays.
    """
    cap = 1024
    out_f = np.empty(cap, np.int64)
    out_i = np.empty(cap, np.int64)
    out_arc = np.empty((cap, 3))
    out_c = np.empty(cap)
    m = 0
    for i in range(n):
        if branch_k[i] > reach:
            continue
        ahead = ((pos[i, 0] - fan_p[0, 0]) * fan_R[0, 0, 2] + (pos[i, 1] - fan_p[0, 1]) * fan_R[0, 1, 2]
                 + (pos[i, 2] - fan_p[0, 2]) * fan_R[0, 2, 2])
        if ahead <= 0.0:
            continue
        for f in range(fan_p.shape[0]):
            dx = pos[i, 0] - fan_p[f, 0]
            dy = pos[i, 1] - fan_p[f, 1]
            dz = pos[i, 2] - fan_p[f, 2]
            z = dx * fan_R[f, 0, 2] + dy * fan_R[f, 1, 2] + dz * fan_R[f, 2, 2]
            if z <= 0.0:
                continue
            x = dx * fan_R[f, 0, 0] + dy * fan_R[f, 1, 0] + dz * fan_R[f, 2, 0]
            y = dx * fan_R[f, 0, 1] + dy * fan_R[f, 1, 1] + dz * fan_R[f, 2, 1]
            r = math.sqrt(x * x + y * y)
            d2 = r * r + z * z
            kappa = 2.0 * r / d2
            if kappa > reach:
                continue
            ell = z if r < 1e-12 else d2 * math.atan2(r, z) / r
            if fan_len[f] + ell + depth[i] > depth_left:
                continue
            phi = math.atan2(y, x) if r > 0.0 else 0.0
            if i != free_node:
                a = kappa * ell
                tl = (math.sin(a) * math.cos(phi), math.sin(a) * math.sin(phi), math.cos(a))
                dot = 0.0
                for k in range(3):
                    t_world = fan_R[f, k, 0] * tl[0] + fan_R[f, k, 1] * tl[1] + fan_R[f, k, 2] * tl[2]
                    dot += t_world * rot[i, k, 2]
                if dot < (target_cone_cos if i == 0 else cone_cos):
                    continue
            if length_cost:
                c = inserted + fan_len[f] + ell + depth[i]
            else:
                nr, nn, c = edge_step(n_rot[i], n_norot[i], force[i], kappa, ell, kappa_max,
                                      F_p_rot, F_p_norot, mu_rot, mu_norot, f_c, single)
                if fan_len[f] > 0.0:
                    nr, nn, c = edge_step(nr, nn, c, fan_kappa[f], fan_len[f], kappa_max, F_p_rot,
                                          F_p_norot, mu_rot, mu_norot, f_c, single)
                c = with_prefix(nr, nn, c, env_rot, env_norot, unstarted_rot, unstarted_norot)
            if m == out_f.size:  # double the buffers, copied element by element (concatenate
                # would compile numba's shape-mismatch messages: seconds of first-run compile)
                new_f = np.empty(2 * m, np.int64)
                new_i = np.empty(2 * m, np.int64)
                new_arc = np.empty((2 * m, 3))
                new_c = np.empty(2 * m)
                for k in range(m):
                    new_f[k], new_i[k], new_c[k] = out_f[k], out_i[k], out_c[k]
                    new_arc[k, 0], new_arc[k, 1], new_arc[k, 2] = out_arc[k, 0], out_arc[k, 1], out_arc[k, 2]
                out_f, out_i, out_arc, out_c = new_f, new_i, new_arc, new_c
            out_f[m] = f
            out_i[m] = i
            out_arc[m, 0] = kappa
            out_arc[m, 1] = phi
            out_arc[m, 2] = ell
            out_c[m] = c
            m += 1
    return out_f[:m], out_i[:m], out_arc[:m], out_c[:m]
