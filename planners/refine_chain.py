"""A plan's arc parameters as a smooth nonlinear program: variables, constraints, derivatives.

Variables (tip to base, :mod:`refine_kernels`): the free arrival direction (w_x, w_y) when the
scene leaves it free, then (kappa_j, phi_j, l_j) of every segment but the last. The last
(base) segment is not a variable: it is the backward arc from frame S-1 to the insertion
region's aim point (``region.aim``, the planner's own connection), so the plan starts exactly
on the insertion region and ends exactly at the target pose for every value of the variables.

Constraints, all written g(theta) >= 0 and evaluated on samples <= 0.5 mm apart:

- clearance: (distance to the obstacles) - (tube radius + planner margin + CLEARANCE_EXTRA)
  at every sample of the input plan within NEAR_CLEARANCE of that; among spheres one row per
  segment and sphere that comes that near, the least over the segment's samples near it (a
  sphere's distance along one arc: smooth up to the sample spacing), in other worlds one row
  per sample; a plan that moves farther is caught by the final check and solved again;
- bounds: min over each chunk (<= CHUNK mm of the plan) of the distance to the box;
- on a patch or the skin, the body side at every sample (min per chunk);
- the last arc: its aim point lies behind the tip (zb > 0), its curvature within its band;
- the insertion length <= max_length; the entry cone (the region's ``admits``) and the target
  cone of a free arrival direction;
- the segment types stay fixed: each curvature within its band ([0, 0.1 kappa_max) rotating,
  [0.1, 0.9] both, (0.9, 1] non-rotating; one band [0, kappa_max] for a single model or the
  length objective), box bounds for the variables and two inequalities for the last arc.

The force objective is the bottleneck max_i F_i(theta), minimised in epigraph form
(min t subject to t >= F_i / c0, c0 the input plan's cost); the length objective is the
insertion length / c0. Derivatives are forward differences of one batched evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from needle_ompl.force import segment_types
from needle_ompl.geometry import frame_from_direction
from needle_ompl.params import NONROTATING_MIN_FRACTION, ROTATING_MAX_FRACTION
from needle_ompl.path import NeedlePath
from needle_ompl.problem import NeedleProblem
from needle_ompl.regions.skin import INSIDE_SLACK
from needle_ompl.world.collision import SAFETY_MARGIN

from .refine_kernels import arc_to_point_raw, arcs_to_point, chain_ends, chain_samples, program_rows

SAMPLE_SPACING = 0.2
"""mm between samples at the input plan's lengths (<= 0.5 mm until a segment grows by 25 %)."""
CHUNK = 5.0
"""mm of plan per clearance constraint."""
CLEARANCE_EXTRA = 0.003
"""mm of clearance asked beyond the planner's own check, so round-off passes it."""
NEAR_CLEARANCE = 3.0
"""mm: samples of the input plan closer than this to the required clearance are constrained."""
NEAR = 25.0
"""mm: spheres farther than this from the input plan are left out of the constraints."""
FD_STEP = 1e-7
"""Forward-difference step in the scaled variables."""
BAND_EPS = 1e-9
CAP = 50.0
"""mm: margins are capped here (a far obstacle adds nothing to the program)."""


@dataclass(frozen=True)
class Band:
    """Curvature interval of one segment's type (1/mm)."""

    low: float
    high: float


def both_band(kappa_max: float) -> Band:
    """The band of segments both rotating and not: [0.1, 0.9] kappa_max."""
    return Band(NONROTATING_MIN_FRACTION * kappa_max, ROTATING_MAX_FRACTION * kappa_max)


def types_matter(problem: NeedleProblem) -> bool:
    """Whether segment types matter (the double model's force objective): one band per type."""
    return not (problem.length_cost or problem.params.is_single)


def bands_for(kappa: np.ndarray, kappa_max: float, typed: bool) -> list[Band]:
    """The band of each curvature: its type's interval, or [0, kappa_max] when untyped."""
    if not typed:
        return [Band(0.0, kappa_max) for _ in kappa]
    lo, hi = NONROTATING_MIN_FRACTION * kappa_max, ROTATING_MAX_FRACTION * kappa_max
    out = []
    for k in kappa:
        if k < lo:
            out.append(Band(0.0, lo * (1.0 - BAND_EPS)))
        elif k > hi:
            out.append(Band(hi * (1.0 + BAND_EPS), kappa_max))
        else:
            out.append(both_band(kappa_max))
    return out


class ChainProgram:
    """The program of one plan (module docstring); ``evaluate`` gives values and Jacobians."""

    def __init__(self, problem: NeedleProblem, path: NeedlePath, bands: list[Band] | None = None) -> None:
        s = problem.scene
        self.problem = problem
        self.length_objective = problem.length_cost
        self.kappa_max = s.needle.kappa_max
        self.max_length = s.needle.max_length
        self.target = np.asarray(s.target, float)
        self.free_dir = problem.free_target_direction
        _, R_end = path.end_pose()
        if self.free_dir:
            self.R0 = frame_from_direction(R_end[:, 2], R_end[:, 0])
        else:
            self.R0 = frame_from_direction(problem.target_rotation[:, 2], R_end[:, 0])
        kap, phi, ell = path.curvature[::-1], path.bend_angle[::-1], path.length[::-1]
        self.n_seg = kap.size
        m = self.n_seg - 1
        P = problem.params
        self.typed = types_matter(problem)
        self.bands = bands if bands is not None else bands_for(kap, self.kappa_max, self.typed)
        self.off = 2 if self.free_dir else 0
        self.n_theta = self.off + 3 * m
        self.scale = np.ones(self.n_theta)
        self.scale[self.off::3] = self.kappa_max
        self.scale[self.off + 2::3] = 10.0
        theta = np.zeros(self.n_theta)
        for j in range(m):
            theta[self.off + 3 * j: self.off + 3 * j + 3] = (
                np.clip(kap[j], self.bands[j].low, self.bands[j].high), phi[j], ell[j])
        self.theta0 = theta
        self.counts = np.maximum(1, np.ceil(ell / SAMPLE_SPACING)).astype(np.int64)
        starts, owner = [], []
        k = 0
        for j in range(self.n_seg):
            pieces = max(1, math.ceil(ell[j] / CHUNK))
            starts += [k + (i * (self.counts[j] + 1)) // pieces for i in range(pieces)]
            owner += [j] * pieces
            k += self.counts[j] + 1
        self.chunks = np.array(starts, np.int64)
        self.chunk_seg = np.array(owner, np.int64)
        """The segment each chunk lies on."""
        self.first = np.array([-1] * self.off + [j for j in range(m) for _ in range(3)], np.int64)
        """Per variable, the first segment (from the tip) it moves; -1: the tip frame, all."""
        self.required = problem.radius + SAFETY_MARGIN + CLEARANCE_EXTRA
        self.region = problem.region
        self.point_region = not getattr(self.region, "is_patch", False)
        r = self.region
        self.skin = r if getattr(r, "body", None) is not None else None
        no_cone = (np.zeros(3), -3.0)
        self.entry_cone = (no_cone if self.skin is not None or r.direction is None or r.max_angle is None
                           else (np.asarray(r.direction, float), math.cos(r.max_angle)))
        axis, cos_max = problem.target_cone
        self.target_cone = ((np.asarray(axis, float), cos_max) if self.free_dir and cos_max > -1.0
                            else no_cone)
        X0 = self.theta0[None, :]
        pts0 = chain_samples(X0, self.last_arcs(X0)[0], self.free_dir, self.target, self.R0, self.counts,
                             np.full(1, -1), *_no_reference(self.n_seg)[:3])[0][0]
        spheres = problem.world.sphere_arrays()
        self.spheres: tuple[np.ndarray, np.ndarray] | None = None
        """The spheres within NEAR of the input plan (None: a world of other obstacles)."""
        if spheres is not None:
            c, r = spheres
            if r.size:
                keep = (np.linalg.norm(pts0[::5, None, :] - c[None, :, :], axis=2) - r).min(axis=0) <= NEAR
                c, r = c[keep], r[keep]
            self.spheres = (np.ascontiguousarray(c), np.ascontiguousarray(r))
            d = np.linalg.norm(pts0[:, None, :] - c[None, :, :], axis=2) - r - self.required
            clear0 = d.min(axis=1) if r.size else np.full(pts0.shape[0], np.inf)
        else:
            clear0 = problem.world.clearance(pts0) - self.required
        self.near = np.flatnonzero(clear0 < NEAR_CLEARANCE).astype(np.int64)
        """The samples whose clearance is a constraint: those within NEAR_CLEARANCE of it."""
        ends = np.cumsum(self.counts + 1)
        self.near_seg = np.searchsorted(ends, self.near, side="right").astype(np.int64)
        """The segment each of those samples lies on."""
        self.pairs = (sphere_pairs(d[self.near], self.near, self.near_seg) if spheres is not None
                      else (_NONE,) * 4)
        """(lo, hi, sphere, segment) of each clearance row among spheres (:func:`sphere_pairs`)."""
        tis = path.tissue
        if tis is None:
            n = self.n_seg
            self.tissue = (np.full(n, P.mu_rot), np.full(n, P.mu_norot), np.full(n, P.f_c))
        else:
            self.tissue = (tis.mu_rot[::-1].copy(), tis.mu_norot[::-1].copy(), tis.f_c[::-1].copy())
        rot, norot = segment_types(np.array([0.5 * (b.low + b.high) for b in self.bands]), P)
        self.rot_type, self.norot_type = rot, norot
        self.c0 = 1.0
        self.evaluations = 0

    # -- variables <-> plans ----------------------------------------------------------------

    def scaled_bounds(self) -> list[tuple[float | None, float | None]]:
        out: list[tuple[float | None, float | None]] = [(None, None)] * self.off
        for j in range(self.n_seg - 1):
            b = self.bands[j]
            out += [(b.low / self.kappa_max, b.high / self.kappa_max), (None, None),
                    (0.0, self.max_length / 10.0)]
        return out

    def last_arcs(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 3) last arcs (kappa, phi, length) and (B,) zb; zb = -1 where no aim exists."""
        P, Q = chain_ends(X, self.free_dir, self.target, self.R0)
        if self.point_region:
            return arcs_to_point(P, Q, self.region.center)
        out = np.empty((X.shape[0], 3))
        zb = np.empty(X.shape[0])
        for b in range(X.shape[0]):
            q = self.region.aim(P[b], Q[b])
            if q is None:
                out[b], zb[b] = (0.0, 0.0, 0.0), -1.0
                continue
            k, ph, L, z = arc_to_point_raw(P[b], Q[b], np.asarray(q, float))
            out[b], zb[b] = (k, ph, L), z
        return out, zb

    def path_of(self, theta: np.ndarray) -> NeedlePath:
        """The forward NeedlePath (base -> tip) of one variable vector."""
        X = theta[None, :]
        last, _ = self.last_arcs(X)
        _, _, _, base_p, base_R = chain_samples(X, last, self.free_dir, self.target, self.R0, self.counts,
                                                np.full(1, -1), *_no_reference(self.n_seg)[:3])
        seg = theta[self.off:].reshape(-1, 3)
        segs = np.vstack([seg, last[0][None, :]])[::-1]
        return NeedlePath(segs[:, 0], segs[:, 1], segs[:, 2], base_p[0], base_R[0])

    # -- values -----------------------------------------------------------------------------

    def evaluate(self, X: np.ndarray, first: np.ndarray | None = None, reference: tuple | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Objective part (B, nF) and constraints g >= 0 (B, nG) of rows of variables X.

        For the force objective the objective part is the terms F_i / c0 (the epigraph
        rows t - F_i / c0 are added by the caller); for the length objective its single
        column is the insertion length / c0. Rows that differ from a reference row only from
        segment ``first[b]`` on reuse its samples and frames (``reference``, from
        :meth:`_evaluate`)."""
        return self._evaluate(X, first, reference)[:2]

    def evaluate_at(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
        """F (nF,) and g (nG,) of one variable vector, with its samples and frames for
        :meth:`jacobians` to reuse."""
        F, g, reference = self._evaluate(theta[None, :])
        return F[0], g[0], reference

    def _evaluate(self, X: np.ndarray, first: np.ndarray | None = None, reference: tuple | None = None):
        self.evaluations += X.shape[0]
        last, zb = self.last_arcs(X)
        s = self.problem.scene
        P = self.problem.params
        spheres = self.spheres is not None
        centers, radii = self.spheres if spheres else (np.zeros((0, 3)), np.zeros(0))
        lo, hi, sphere, pair_seg = self.pairs  # empty in other worlds: the world's clearance, below
        F, g, pts, seg_p, seg_R, base_p, base_R, margins, clear = program_rows(
            X, last, zb, self.free_dir, self.target, self.R0, self.counts, self.chunks, lo, hi, sphere,
            centers, radii,
            self.required, s.bounds_low, s.bounds_high, CAP, self.bands[-1].low, self.bands[-1].high,
            self.kappa_max, self.max_length, *self.entry_cone, *self.target_cone, self.length_objective,
            self.rot_type, self.norot_type, P.is_single, P.F_p_rot, P.F_p_norot, *self.tissue, self.c0,
            np.full(X.shape[0], -1) if first is None else first, self.chunk_seg, pair_seg,
            *(reference if reference is not None else _no_reference(self.n_seg)))
        groups = [g]
        B = pts.shape[0]
        if not spheres and self.near.size:
            world = self.problem.world.clearance(pts[:, self.near].reshape(-1, 3)).reshape(B, -1)
            groups.append(np.minimum(world - self.required, CAP))
        inside = self._inside(pts)
        if inside is not None:
            groups.append(np.minimum.reduceat(np.minimum(inside, CAP), self.chunks, axis=1))
        if self.skin is not None:
            groups.append(self._skin_entry(base_p, base_R))
        g = np.concatenate(groups, axis=1) if len(groups) > 1 else g
        return F, g, (pts[0], seg_p[0], seg_R[0], margins[0], clear[0])

    def _inside(self, pts: np.ndarray) -> np.ndarray | None:
        """Body-side margin at every sample on a patch (plane) or the skin (depth), else None."""
        r = self.region
        if self.point_region:
            return None
        if self.skin is None:
            return (pts - r.center) @ r.direction + 1e-6
        B = pts.shape[0]
        return r.depth.clearance(pts.reshape(-1, 3)).reshape(B, -1) + INSIDE_SLACK

    def _skin_entry(self, base_p: np.ndarray, base_R: np.ndarray) -> np.ndarray:
        """The skin's admission margins: both normals within its angle, the excluded balls."""
        r = self.skin
        zs = base_R[:, :, 2]
        cols = [np.array([min(float(r.normal(p) @ z), float(r.smooth_normal(p) @ z)) - r.cos_max
                          for p, z in zip(base_p, zs, strict=True)])]
        cols += [np.linalg.norm(base_p - c, axis=1) - rad for c, rad in r.excluded]
        return np.column_stack(cols)

    def jacobians(self, theta: np.ndarray, F: np.ndarray, g: np.ndarray, reference: tuple
                  ) -> tuple[np.ndarray, np.ndarray]:
        """(dF/dx, dg/dx) at theta, where :meth:`evaluate_at` gave F, g and ``reference``, in
        the scaled variables x = theta / scale (forward differences, one batch)."""
        X = np.repeat(theta[None, :], self.n_theta, axis=0)
        X += np.diag(FD_STEP * self.scale)
        Fs, gs = self.evaluate(X, self.first, reference)
        return (Fs - F).T / FD_STEP, (gs - g).T / FD_STEP


_NONE = np.zeros(0, np.int64)
"""No pairs: the sphere kernel's rows in a world of other obstacles."""


def sphere_pairs(d: np.ndarray, near: np.ndarray, near_seg: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The clearance rows among spheres, from the clearances d (q, K) of the ``near`` samples
    from each sphere: for each segment j and sphere k that a sample of those on j comes within
    NEAR_CLEARANCE of, the samples lo .. hi-1 spanning those (the kernel takes the least
    distance over them), k and j."""
    if near.size == 0 or d.shape[1] == 0:
        return (_NONE,) * 4
    rows: list[tuple[int, int, int, int]] = []
    for j in np.unique(near_seg):
        on = near_seg == j
        for k in np.flatnonzero((d[on] < NEAR_CLEARANCE).any(axis=0)):
            idx = near[on][d[on][:, k] < NEAR_CLEARANCE]
            rows.append((int(idx.min()), int(idx.max()) + 1, int(k), int(j)))
    lo, hi, sphere, seg = (np.array(c, np.int64) for c in zip(*rows, strict=True))
    return lo, hi, sphere, seg


def _no_reference(n_seg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Empty reference arrays (no row reuses another's)."""
    return np.zeros((1, 3)), np.zeros((n_seg, 3)), np.zeros((n_seg, 3, 3)), np.zeros(1), np.zeros(1)
