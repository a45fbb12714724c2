"""Compiled kernels of plan refinement: a plan as a backward chain of arcs from the target.

A plan with S segments is read tip to base: the tip frame (p_T, R_T) at the target and the
backward arcs (kappa_j, phi_j, l_j), j = 0 (at the tip) .. S-1 (at the base). Segment j runs
from frame j back to frame j+1:

    p_{j+1} = p_j + R_j dp(kappa_j, phi_j, -l_j),    R_{j+1} = R_j Rot(b_j, -kappa_j l_j),

with dp and the binormal b_j = (-sin phi_j, cos phi_j, 0) of :mod:`needle_ompl.geometry`.
A free arrival direction turns the tip frame by R_T = R_T0 Rot((w_x, w_y, 0)) (about the
frame's own x and y axes; a roll would only shift every phi).

Force terms (uniform or per-segment tissue, the types of segments fixed): a track T starts at
the first segment from the tip of its type with n = F_p,T and, from there to the base, after
every segment j becomes n <- n e^a + mu f_c l expm1(a)/a (a = mu kappa l); the bottleneck of
the plan is the largest term kappa_j n_T after segment j (:func:`needle_ompl.force.edge_step`
applied segment by segment).

Every kernel evaluates a batch of parameter vectors (rows) at once, for finite differences.
"""

from __future__ import annotations

import math

import numpy as np

from needle_ompl.force import proximal_force_scalar
from needle_ompl.jit import numba

from .rgrrt_tree import arc_back_into, turn_into


@numba.njit(cache=True)
def _copy(src, dst):
    """dst[...] = src for arrays of one shape, element by element (a slice assignment would
    compile numba's shape-mismatch error formatting, seconds of first-run compile)."""
    for idx in np.ndindex(src.shape):
        dst[idx] = src[idx]


@numba.njit(cache=True)
def _tip_frame_into(R0, wx, wy, out):
    """out = R0 Rot((wx, wy, 0)): the tip frame turned about its own x and y axes (Rodrigues)."""
    a = math.hypot(wx, wy)
    if a < 1e-300:
        _copy(R0, out)
        return
    turn_into(R0, wx / a, wy / a, math.cos(a), math.sin(a), out)


@numba.njit(cache=True)
def tip_frame(R0, wx, wy):
    """R0 Rot((wx, wy, 0)): the tip frame turned about its own x and y axes (Rodrigues)."""
    out = np.empty((3, 3))
    _tip_frame_into(R0, wx, wy, out)
    return out


@numba.njit(cache=True)
def _start_frame(target, R0, free_dir, wx, wy, p, R):
    """(p, R) = the chain's tip frame: the target and R0, turned by (wx, wy) if ``free_dir``."""
    _copy(target, p)
    if free_dir:
        _tip_frame_into(R0, wx, wy, R)
    else:
        _copy(R0, R)


@numba.njit(cache=True)
def chain_ends(X, free_dir, target, R0):
    """Frames at the base end of every row's segments: (B, 3) positions, (B, 3, 3) rotations.

    Row layout: [w_x, w_y] if ``free_dir``, then (kappa_j, phi_j, l_j) tip to base.
    """
    B = X.shape[0]
    off = 2 if free_dir else 0
    m = (X.shape[1] - off) // 3
    P = np.empty((B, 3))
    Q = np.empty((B, 3, 3))
    p = np.empty(3)
    R = np.empty((3, 3))
    p2 = np.empty(3)
    R2 = np.empty((3, 3))
    for b in range(B):
        _start_frame(target, R0, free_dir, X[b, 0], X[b, 1], p, R)
        for j in range(m):
            arc_back_into(p, R, X[b, off + 3 * j], X[b, off + 3 * j + 1], -X[b, off + 3 * j + 2], p2, R2)
            _copy(p2, p)
            _copy(R2, R)
        _copy(p, P[b])
        _copy(R, Q[b])
    return P, Q


@numba.njit(cache=True)
def arc_to_point_raw(p, R, q):
    """The backward arc from (p, R) ending at q, without limits: (kappa, phi, length, zb) with
    zb the distance of q behind the tip along -z (arc_to_point needs zb > 0)."""
    v0 = R[0, 0] * (q[0] - p[0]) + R[1, 0] * (q[1] - p[1]) + R[2, 0] * (q[2] - p[2])
    v1 = R[0, 1] * (q[0] - p[0]) + R[1, 1] * (q[1] - p[1]) + R[2, 1] * (q[2] - p[2])
    zb = -(R[0, 2] * (q[0] - p[0]) + R[1, 2] * (q[1] - p[1]) + R[2, 2] * (q[2] - p[2]))
    r = math.hypot(v0, v1)
    d2 = r * r + zb * zb
    if d2 <= 0.0:
        return 0.0, 0.0, 0.0, zb
    kappa = 2.0 * r / d2
    if r < 1e-12:
        return kappa, 0.0, zb, zb
    return kappa, math.atan2(v1, v0), d2 * math.atan2(r, zb) / r, zb


@numba.njit(cache=True)
def arcs_to_point(P, Q, q):
    """:func:`arc_to_point_raw` from every frame (P[b], Q[b]) to one point q: (B, 3) arcs
    (kappa, phi, length) and (B,) zb."""
    B = P.shape[0]
    arcs = np.empty((B, 3))
    zb = np.empty(B)
    for b in range(B):
        k, ph, L, z = arc_to_point_raw(P[b], Q[b], q)
        arcs[b, 0], arcs[b, 1], arcs[b, 2], zb[b] = k, ph, L, z
    return arcs, zb


@numba.njit(cache=True)
def chain_samples(X, last, free_dir, target, R0, counts, first, ref_pts, ref_p, ref_R):
    """Samples of every row's whole chain (free segments, then the last arc ``last[b]`` =
    (kappa, phi, length)): points (B, M, 3) with M = sum(counts + 1), segment j sampled at
    counts[j] + 1 evenly spaced arc lengths, both ends included; the frames at the tip end of
    every segment (B, S, 3), (B, S, 3, 3); and the base frames.

    A row with first[b] = j >= 0 differs from a reference row only from segment j on: its
    samples before segment j are copied from ``ref_pts`` and its chain starts from the
    reference frame ``ref_p[j]``, ``ref_R[j]`` (finite differences move one segment at a time).
    Along a segment the sines and cosines follow by the angle-addition recurrence.
    """
    B = X.shape[0]
    off = 2 if free_dir else 0
    m = (X.shape[1] - off) // 3
    offsets = np.empty(m + 2, np.int64)
    offsets[0] = 0
    for j in range(m + 1):
        offsets[j + 1] = offsets[j] + counts[j] + 1
    M = offsets[m + 1]
    pts = np.empty((B, M, 3))
    seg_p = np.empty((B, m + 1, 3))
    seg_R = np.empty((B, m + 1, 3, 3))
    base_p = np.empty((B, 3))
    base_R = np.empty((B, 3, 3))
    p = np.empty(3)
    R = np.empty((3, 3))
    p2 = np.empty(3)
    R2 = np.empty((3, 3))
    for b in range(B):
        j0 = first[b]
        if j0 > 0:
            _copy(ref_pts[: offsets[j0]], pts[b, : offsets[j0]])
            _copy(ref_p[:j0], seg_p[b, :j0])
            _copy(ref_R[:j0], seg_R[b, :j0])
            _copy(ref_p[j0], p)
            _copy(ref_R[j0], R)
        else:
            j0 = 0
            _start_frame(target, R0, free_dir, X[b, 0], X[b, 1], p, R)
        for j in range(j0, m + 1):
            if j < m:
                kap, ph, ell = X[b, off + 3 * j], X[b, off + 3 * j + 1], X[b, off + 3 * j + 2]
            else:
                kap, ph, ell = last[b, 0], last[b, 1], last[b, 2]
            _copy(p, seg_p[b, j])
            _copy(R, seg_R[b, j])
            c = counts[j]
            cs, sn = math.cos(ph), math.sin(ph)
            ux = R[0, 0] * cs + R[0, 1] * sn
            uy = R[1, 0] * cs + R[1, 1] * sn
            uz = R[2, 0] * cs + R[2, 1] * sn
            du = -ell / c
            a_step = kap * du
            cd, sd = math.cos(a_step), math.sin(a_step)
            ca, sa = 1.0, 0.0
            small = abs(kap * ell) < 1e-6
            for i in range(c + 1):
                u = du * i
                if small:
                    lat = kap * u * u / 2.0
                    ax = u
                else:
                    lat = (1.0 - ca) / kap
                    ax = sa / kap
                    ca, sa = ca * cd - sa * sd, sa * cd + ca * sd
                k = offsets[j] + i
                pts[b, k, 0] = p[0] + ux * lat + R[0, 2] * ax
                pts[b, k, 1] = p[1] + uy * lat + R[1, 2] * ax
                pts[b, k, 2] = p[2] + uz * lat + R[2, 2] * ax
            arc_back_into(p, R, kap, ph, -ell, p2, R2)
            _copy(p2, p)
            _copy(R2, R)
        _copy(p, base_p[b])
        _copy(R, base_R[b])
    return pts, seg_p, seg_R, base_p, base_R


@numba.njit(cache=True)
def chunk_margins(pts, starts, low, high, cap, first, chunk_seg, ref):
    """Per chunk of samples (chunk c = samples starts[c] .. starts[c+1]-1 of each row of
    (B, M, 3)): min over its samples of the distance to the box low..high (min(x - low,
    high - x)), capped at ``cap``: (B, C). A row with first[b] = j >= 0 copies the reference
    margins ``ref`` of the chunks on segments before j (``chunk_seg``)."""
    B, M = pts.shape[0], pts.shape[1]
    C = starts.size
    out = np.empty((B, C))
    for b in range(B):
        for c in range(C):
            if chunk_seg[c] < first[b]:
                out[b, c] = ref[c]
                continue
            i1 = starts[c + 1] if c + 1 < C else M
            best = cap
            for i in range(starts[c], i1):
                x, y, z = pts[b, i, 0], pts[b, i, 1], pts[b, i, 2]
                best = min(best, x - low[0], y - low[1], z - low[2], high[0] - x, high[1] - y, high[2] - z)
            out[b, c] = best
    return out


@numba.njit(cache=True)
def pair_clearance(pts, lo, hi, sphere, centers, radii, required, cap, first, pair_seg, ref):
    """Per pair q (the samples lo[q] .. hi[q]-1 of one segment and the sphere ``sphere[q]``):
    min over those samples of |x - c| - r - required, capped: (B, Q). A row with first[b] = j
    >= 0 copies the reference values ``ref`` of the pairs on segments before j (``pair_seg``)."""
    B = pts.shape[0]
    out = np.empty((B, lo.size))
    for b in range(B):
        for q in range(lo.size):
            if pair_seg[q] < first[b]:
                out[b, q] = ref[q]
                continue
            k = sphere[q]
            best = cap
            for i in range(lo[q], hi[q]):
                dx = pts[b, i, 0] - centers[k, 0]
                dy = pts[b, i, 1] - centers[k, 1]
                dz = pts[b, i, 2] - centers[k, 2]
                d = math.sqrt(dx * dx + dy * dy + dz * dz) - radii[k] - required
                if d < best:
                    best = d
            out[b, q] = best
    return out


@numba.njit(cache=True)
def force_terms(kap, ell, rot_type, norot_type, single, F_p_rot, F_p_norot, mu_rot, mu_norot, f_c):
    """Bottleneck terms kappa_j n_T(after j) of every row of (B, S) curvatures and lengths
    (tip to base), track "rot" then "norot" from its first segment of its type: (B, nT)."""
    B, S = kap.shape
    s_rot = -1
    s_norot = -1
    for j in range(S):
        if s_rot < 0 and rot_type[j]:
            s_rot = j
        if s_norot < 0 and norot_type[j] and not single:
            s_norot = j
    n_t = (S - s_rot if s_rot >= 0 else 0) + (S - s_norot if s_norot >= 0 else 0)
    out = np.zeros((B, n_t))
    for b in range(B):
        t = 0
        for track in range(2):
            start = s_rot if track == 0 else s_norot
            if start < 0:
                continue
            n = F_p_rot if track == 0 else F_p_norot
            for j in range(start, S):
                mu = mu_rot[j] if track == 0 else mu_norot[j]
                n = proximal_force_scalar(n, kap[b, j], ell[b, j], mu, f_c[j])
                out[b, t] = kap[b, j] * n
                t += 1
    return out


@numba.njit(cache=True)
def _divide(x, c):
    """x / c, and for c = 0 what IEEE division gives (a signed inf, nan for 0 / 0) instead of
    numba's ZeroDivisionError (a straight plan has c0 = 0)."""
    if c != 0.0:
        return x / c
    if x != x or x == 0.0:
        return math.nan
    return math.copysign(math.inf, x) * math.copysign(1.0, c)


@numba.njit(cache=True)
def program_rows(X, last, zb, free_dir, target, R0, counts, starts, lo, hi, sphere, centers, radii, required,
                 low, high, cap, band_lo, band_hi, kappa_max, max_length, entry_dir, entry_cos,
                 target_axis, target_cos, length_objective, rot_type, norot_type, single, F_p_rot,
                 F_p_norot, mu_rot, mu_norot, f_c, c0, first, chunk_seg, pair_seg, ref_pts, ref_p, ref_R,
                 ref_margins, ref_clear):
    """Objective part F (B, nF) and constraints g >= 0 (B, nG) of every row of variables X
    with its last arc ``last`` (and zb) given, plus the samples, the segments' tip-end frames,
    the base frames, the chunk margins and the sphere clearances (``first`` and the
    references: :func:`chain_samples`).

    g = [chunk margins (bounds), clearance of each (segment, sphere) pair (:func:`pair_clearance`),
    zb, the last arc's curvature above band_lo and below band_hi (/ kappa_max), (max_length - L) / max_length,
    the entry cone z_0 . entry_dir - entry_cos (if entry_cos > -2), the target cone (if
    target_cos > -2)];
    F = the bottleneck terms / c0, or the insertion length L / c0 (``length_objective``).
    A row whose last arc has no aim (zb <= 0) gets -1 in the last arc's rows.
    """
    pts, seg_p, seg_R, base_p, base_R = chain_samples(X, last, free_dir, target, R0, counts, first, ref_pts,
                                                      ref_p, ref_R)
    margins = chunk_margins(pts, starts, low, high, cap, first, chunk_seg, ref_margins)
    clear = pair_clearance(pts, lo, hi, sphere, centers, radii, required, cap, first, pair_seg, ref_clear)
    B = X.shape[0]
    off = 2 if free_dir else 0
    m = (X.shape[1] - off) // 3
    kap = np.empty((B, m + 1))
    ell = np.empty((B, m + 1))
    for b in range(B):
        for j in range(m):
            kap[b, j] = X[b, off + 3 * j]
            ell[b, j] = X[b, off + 3 * j + 2]
        kap[b, m] = last[b, 0]
        ell[b, m] = last[b, 2]
    C = margins.shape[1] + lo.size
    extra = 4 + (1 if entry_cos > -2.0 else 0) + (1 if target_cos > -2.0 else 0)
    g = np.empty((B, C + extra))
    total = np.empty(B)
    Rt = np.empty((3, 3))
    for b in range(B):
        _copy(margins[b], g[b, : margins.shape[1]])
        _copy(clear[b], g[b, margins.shape[1]: C])
        total[b] = 0.0
        for j in range(m + 1):
            total[b] += ell[b, j]
        ok = zb[b] > 0.0
        g[b, C] = zb[b] if ok else -1.0
        g[b, C + 1] = (kap[b, m] - band_lo) / kappa_max if ok else -1.0
        g[b, C + 2] = (band_hi - kap[b, m]) / kappa_max if ok else -1.0
        g[b, C + 3] = (max_length - total[b]) / max_length
        k = C + 4
        if entry_cos > -2.0:
            g[b, k] = (base_R[b, 0, 2] * entry_dir[0] + base_R[b, 1, 2] * entry_dir[1]
                       + base_R[b, 2, 2] * entry_dir[2]) - entry_cos
            k += 1
        if target_cos > -2.0:
            _tip_frame_into(R0, X[b, 0], X[b, 1], Rt)
            g[b, k] = (Rt[0, 2] * target_axis[0] + Rt[1, 2] * target_axis[1] + Rt[2, 2] * target_axis[2]
                       - target_cos)
    if length_objective:
        F = np.empty((B, 1))
        for b in range(B):
            F[b, 0] = _divide(total[b], c0)
    else:
        F = force_terms(kap, ell, rot_type, norot_type, single, F_p_rot, F_p_norot, mu_rot, mu_norot, f_c)
        for b in range(B):
            for t in range(F.shape[1]):
                F[b, t] = _divide(F[b, t], c0)
    return F, g, pts, seg_p, seg_R, base_p, base_R, margins, clear
