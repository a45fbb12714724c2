"""Cosserat-string shaft-to-tissue force model, evaluated in closed form tip to base.

The needle on its path (arc length s from the base, s = 0, to the tip, s = L) carries an
internal compressive force n(s) with

    dn/ds = -mu(s) (f_c(s) + kappa(s) n(s)),    n(L) = F_p,

and presses on the tissue with f_perp(s) = kappa(s) n(s). On a segment of length l with
constant kappa, mu, f_c and force n_d at its distal end, at distance u back from that end,

    n(u) = n_d e^a + mu f_c u expm1(a)/a,    a = mu kappa u,

which is stable as kappa -> 0 (n(u) = n_d + mu f_c u) and for mu = 0 (n constant). n is
monotone on each segment, so the largest f_perp of a segment sits at its proximal end.
Overflow (mu kappa L of several hundred) gives n = inf and cost = inf, never NaN.

Bottleneck cost (follow-the-leader): the largest f_perp over every intermediate shape. For
the double model the shaft uses the parameter set of the segment the tip is in; the maximum
over time equals, for each set, the maximum f_perp of the prefix ending at the distal end of
the distal-most segment of that set's type, maximised over the sets (the two-track rule).

Segments are given base -> tip as arrays of curvature (1/mm) and length (mm); per-segment
tissue (mu_rot, mu_norot, f_c) may override the model's constants (heterogeneous tissue).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .jit import numba
from .params import NONROTATING_MIN_FRACTION, ROTATING_MAX_FRACTION, ForceParams

UNSTARTED = -1.0
"""Marker of a force track that has not met a segment of its type yet (n is never < 0)."""
_EXP_MAX = 709.0


@dataclass(frozen=True)
class Tissue:
    """Per-segment friction (mu_rot, mu_norot) and compression f_c, each an (S,) array."""

    mu_rot: np.ndarray
    mu_norot: np.ndarray
    f_c: np.ndarray

    @classmethod
    def uniform(cls, params: ForceParams, n_segments: int) -> Tissue:
        ones = np.ones(n_segments)
        return cls(ones * params.mu_rot, ones * params.mu_norot, ones * params.f_c)

    def mu(self, track: str) -> np.ndarray:
        return self.mu_rot if track == "rot" else self.mu_norot


def proximal_force(n_d, kappa, length, mu, f_c):
    """n at the proximal end of a segment: n_d e^a + mu f_c l expm1(a)/a, a = mu kappa l.

    Broadcasts over numpy arrays; inf where it overflows, never NaN for finite inputs.
    """
    n_d, kappa, length, mu, f_c = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (n_d, kappa, length, mu, f_c))
    )
    a = mu * kappa * length
    drive = mu * f_c * length
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        growth = np.exp(np.minimum(a, _EXP_MAX + 1.0))
        growth = np.where(a > _EXP_MAX, np.inf, growth)
        phi1 = np.where(a > 0.0, np.expm1(np.minimum(a, _EXP_MAX + 1.0)) / np.where(a > 0, a, 1.0), 1.0)
        phi1 = np.where(a > _EXP_MAX, np.inf, phi1)
        out = np.where(n_d == 0.0, 0.0, n_d * growth) + np.where(drive == 0.0, 0.0, drive * phi1)
    return out


@numba.njit(cache=True)
def proximal_force_scalar(n_d: float, kappa: float, length: float, mu: float, f_c: float) -> float:
    """Scalar twin of :func:`proximal_force` (compiled; callable from Python and from kernels)."""
    a = mu * kappa * length
    drive = mu * f_c * length
    if a <= 0.0:
        return n_d + drive
    if a > _EXP_MAX:
        return math.inf if (n_d > 0.0 or drive > 0.0) else 0.0
    out = n_d * math.exp(a) if n_d > 0.0 else 0.0
    if drive > 0.0:
        out += drive * math.expm1(a) / a
    return out


@numba.njit(cache=True)
def edge_step(
    n_rot: float,
    n_norot: float,
    cost: float,
    kappa: float,
    length: float,
    kappa_max: float,
    F_p_rot: float,
    F_p_norot: float,
    mu_rot: float,
    mu_norot: float,
    f_c: float,
    single: bool,
) -> tuple[float, float, float]:
    """O(1) update of the force tracks when a backward search adds one proximal segment.

    (n_rot, n_norot) are the running internal forces at the proximal end of the partial path
    (``UNSTARTED`` if that track has not met a segment of its type); ``cost`` is the partial
    path's bottleneck. A track starts at its F_p at the distal end of the first segment of its
    type. The single model uses only ``n_rot``. Returns the new (n_rot, n_norot, cost).
    Compiled, so kernels (the closed-loop replanner's) call it too.
    """
    if single or kappa <= ROTATING_MAX_FRACTION * kappa_max:
        if n_rot < 0.0:
            n_rot = F_p_rot
        n_rot = proximal_force_scalar(n_rot, kappa, length, mu_rot, f_c)
        if kappa > 0.0 and kappa * n_rot > cost:
            cost = kappa * n_rot
    elif n_rot >= 0.0:
        n_rot = proximal_force_scalar(n_rot, kappa, length, mu_rot, f_c)
        if kappa * n_rot > cost:
            cost = kappa * n_rot
    if single:
        return n_rot, n_norot, cost
    if kappa >= NONROTATING_MIN_FRACTION * kappa_max:
        if n_norot < 0.0:
            n_norot = F_p_norot
        n_norot = proximal_force_scalar(n_norot, kappa, length, mu_norot, f_c)
        if kappa * n_norot > cost:
            cost = kappa * n_norot
    elif n_norot >= 0.0:
        n_norot = proximal_force_scalar(n_norot, kappa, length, mu_norot, f_c)
        if kappa > 0.0 and kappa * n_norot > cost:
            cost = kappa * n_norot
    return n_rot, n_norot, cost


def edge_update(state: tuple[float, float, float], kappa: float, length: float,
                params: ForceParams, mu_rot: float | None = None, mu_norot: float | None = None,
                f_c: float | None = None) -> tuple[float, float, float]:
    """:func:`edge_step` with the model's constants (optionally this edge's tissue values)."""
    return edge_step(
        state[0], state[1], state[2], kappa, length, params.kappa_max,
        params.F_p_rot, params.F_p_norot,
        params.mu_rot if mu_rot is None else mu_rot,
        params.mu_norot if mu_norot is None else mu_norot,
        params.f_c if f_c is None else f_c,
        params.is_single,
    )


INITIAL_STATE = (UNSTARTED, UNSTARTED, 0.0)
"""Force tracks at the target before any segment: nothing started, cost 0."""


# --------------------------------------------------------------------------------------------
# Whole paths


def segment_types(kappa: np.ndarray, params: ForceParams) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (rotating, non-rotating) masks; a single model counts every segment as both."""
    kappa = np.asarray(kappa, dtype=float)
    if params.is_single:
        ones = np.ones(kappa.shape, dtype=bool)
        return ones, ones
    return (kappa <= ROTATING_MAX_FRACTION * params.kappa_max,
            kappa >= NONROTATING_MIN_FRACTION * params.kappa_max)


def _tracks(params: ForceParams) -> tuple[str, ...]:
    return ("rot",) if params.is_single else ("rot", "norot")


def _tissue(params: ForceParams, tissue: Tissue | None, n: int) -> Tissue:
    return Tissue.uniform(params, n) if tissue is None else tissue


def distal_forces(kappa, length, F_p: float, mu, f_c) -> np.ndarray:
    """n at every segment boundary, integrated tip to base from n(L) = F_p.

    Returns an (S+1,) array: ``n[i]`` is n at the proximal end of segment i (so ``n[0]`` is the
    insertion force) and ``n[S] = F_p`` at the tip.
    """
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    mu = np.broadcast_to(np.asarray(mu, float), kappa.shape)
    f_c = np.broadcast_to(np.asarray(f_c, float), kappa.shape)
    n = np.empty(kappa.size + 1)
    n[-1] = F_p
    for i in range(kappa.size - 1, -1, -1):
        n[i] = proximal_force_scalar(float(n[i + 1]), float(kappa[i]), float(length[i]),
                                     float(mu[i]), float(f_c[i]))
    return n


@dataclass(frozen=True)
class Bottleneck:
    """The bottleneck cost of an insertion and where it happens.

    ``cost`` in mN/mm; ``segment``: index of the segment whose proximal end carries the peak;
    ``s``: its arc length from the base (mm); ``depth``: the insertion depth (tip arc length)
    of the shape that carries it; ``track``: "rot" or "norot" (always "rot" for single).
    """

    cost: float
    segment: int
    s: float
    depth: float
    track: str


def bottleneck(kappa, length, params: ForceParams, tissue: Tissue | None = None) -> Bottleneck:
    """Largest f_perp over every intermediate shape of the insertion (two-track rule)."""
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    tis = _tissue(params, tissue, kappa.size)
    bounds = np.concatenate([[0.0], np.cumsum(length)])
    best = Bottleneck(0.0, 0, 0.0, 0.0, "rot")
    types = dict(zip(("rot", "norot"), segment_types(kappa, params), strict=True))
    for track in _tracks(params):
        idx = np.flatnonzero(types[track])
        if idx.size == 0:
            continue
        last = int(idx[-1])
        F_p, _ = params.track(track)
        n = distal_forces(kappa[: last + 1], length[: last + 1], F_p,
                          tis.mu(track)[: last + 1], tis.f_c[: last + 1])
        with np.errstate(invalid="ignore"):
            f = np.where(kappa[: last + 1] > 0.0, kappa[: last + 1] * n[:-1], 0.0)
        if f.size and f.max() > best.cost:
            i = int(np.argmax(f))
            best = Bottleneck(float(f[i]), i, float(bounds[i]), float(bounds[last + 1]), track)
    return best


def bottleneck_cost(kappa, length, params: ForceParams, tissue: Tissue | None = None) -> float:
    """The bottleneck cost alone (mN/mm)."""
    return bottleneck(kappa, length, params, tissue).cost


def end_tracks(kappa, params: ForceParams) -> tuple[str, ...]:
    """Parameter sets in force at the end of insertion (two when the last segment duty-cycles)."""
    kappa = np.asarray(kappa, float)
    if params.is_single or kappa.size == 0:
        return ("rot",)
    rot, norot = segment_types(kappa[-1:], params)
    return tuple(t for t, on in (("rot", rot[0]), ("norot", norot[0])) if on)


def insertion_force(kappa, length, params: ForceParams, tissue: Tissue | None = None) -> float:
    """n(0) of the final shape (mN) with the set(s) in force at the end; the larger if two."""
    kappa = np.asarray(kappa, float)
    tis = _tissue(params, tissue, kappa.size)
    out = 0.0
    for track in end_tracks(kappa, params):
        F_p, _ = params.track(track)
        out = max(out, float(distal_forces(kappa, length, F_p, tis.mu(track), tis.f_c)[0]))
    return out


def tip_force(kappa, length, params: ForceParams, F_ins: float, track: str | None = None,
              tissue: Tissue | None = None) -> float:
    """Forward mode: the tip force F_p that a known insertion force F_ins (mN) delivers.

    n(0) is affine in the tip force, n(0) = A F_p + B (A = exp(sum mu kappa l), B = n(0) for
    F_p = 0), so F_p = (F_ins - B) / A. A negative result means F_ins cannot overcome the
    shaft friction. ``track`` defaults to the (first) set in force at the end of insertion.
    """
    kappa = np.asarray(kappa, float)
    tis = _tissue(params, tissue, kappa.size)
    track = track or end_tracks(kappa, params)[0]
    mu = tis.mu(track)
    B = float(distal_forces(kappa, length, 0.0, mu, tis.f_c)[0])
    A = math.exp(min(float(np.sum(mu * kappa * np.asarray(length, float))), _EXP_MAX + 1))
    if math.isinf(A):
        return 0.0 if math.isfinite(B) else math.nan
    return (F_ins - B) / A


# --------------------------------------------------------------------------------------------
# Profiles and intermediate shapes


def prefix(kappa, length, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Segments of the shape whose tip is at insertion depth ``depth`` (mm)."""
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    bounds = np.cumsum(length)
    k = int(np.searchsorted(bounds, depth, side="left"))
    k = min(k, kappa.size - 1)
    lengths = length[: k + 1].copy()
    lengths[-1] = max(0.0, depth - (bounds[k] - length[k]))
    return kappa[: k + 1], lengths


def shape_cost(kappa, length, params: ForceParams, tissue: Tissue | None = None) -> float:
    """Max f_perp of one needle shape (tip at its end) with the set(s) of its tip segment."""
    kappa = np.asarray(kappa, float)
    tis = _tissue(params, tissue, kappa.size)
    out = 0.0
    for track in end_tracks(kappa, params):
        F_p, _ = params.track(track)
        n = distal_forces(kappa, length, F_p, tis.mu(track), tis.f_c)
        with np.errstate(invalid="ignore"):
            f = np.where(kappa > 0.0, kappa * n[:-1], 0.0)
        out = max(out, float(f.max()) if f.size else 0.0)
    return out


@dataclass(frozen=True)
class Profile:
    """n(s) (mN) and f_perp(s) (mN/mm) sampled at arc lengths s (mm) of one shape."""

    s: np.ndarray
    n: np.ndarray
    f_perp: np.ndarray
    segment: np.ndarray


def profile(kappa, length, params: ForceParams, s: np.ndarray | None = None,
            spacing: float = 0.5, tissue: Tissue | None = None) -> Profile:
    """n and f_perp along the final shape at arc lengths ``s`` (default: every ``spacing``).

    Uses the set(s) in force at the end of insertion, pointwise the larger where two apply.
    Samples on a segment boundary take the distal segment's curvature, except at the tip.
    """
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    tis = _tissue(params, tissue, kappa.size)
    bounds = np.concatenate([[0.0], np.cumsum(length)])
    total = float(bounds[-1])
    if s is None:
        count = max(2, int(math.ceil(total / spacing)) + 1)
        s = np.unique(np.concatenate([np.linspace(0.0, total, count), bounds]))
    s = np.asarray(s, float)
    seg = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, kappa.size - 1)
    u = bounds[seg + 1] - s
    n_out = np.zeros_like(s)
    for track in end_tracks(kappa, params):
        F_p, _ = params.track(track)
        mu = tis.mu(track)
        n_nodes = distal_forces(kappa, length, F_p, mu, tis.f_c)
        n_out = np.maximum(n_out, proximal_force(n_nodes[seg + 1], kappa[seg], u, mu[seg], tis.f_c[seg]))
    with np.errstate(invalid="ignore"):
        f = np.where(kappa[seg] > 0.0, kappa[seg] * n_out, 0.0)
    return Profile(s, n_out, f, seg)


def shear_depth(kappa, length, params: ForceParams, f_shear: float,
                tissue: Tissue | None = None) -> float | None:
    """Smallest insertion depth (mm) at which the current shape's max f_perp exceeds f_shear.

    None if it never does. Within a segment the shape cost is continuous and non-decreasing in
    depth (bisection brackets it, to 1e-9 mm); it may jump at a join where the parameter set
    changes (then the join is the depth); at depth 0+ it is already kappa_1 F_p.
    """
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    tis = _tissue(params, tissue, kappa.size)
    bounds = np.concatenate([[0.0], np.cumsum(length)])

    def cost_at(k: int, u: float) -> float:
        lengths = length[: k + 1].copy()
        lengths[-1] = u
        sub = Tissue(tis.mu_rot[: k + 1], tis.mu_norot[: k + 1], tis.f_c[: k + 1])
        return shape_cost(kappa[: k + 1], lengths, params, sub)

    for k in range(kappa.size):
        if cost_at(k, 0.0) > f_shear:
            return float(bounds[k])
        if length[k] > 0.0 and cost_at(k, float(length[k])) > f_shear:
            return float(bounds[k] + _first_above(lambda x, k=k: cost_at(k, x), f_shear,
                                                  float(length[k]), SHEAR_DEPTH_TOL))
    return None


SHEAR_DEPTH_TOL = 1e-9
"""mm: how closely :func:`shear_depth` brackets the depth within a segment."""


def _first_above(cost: Callable[[float], float], level: float, hi: float, tol: float) -> float:
    """The u in [0, hi] where a continuous non-decreasing ``cost`` with cost(0) <= level <
    cost(hi) first exceeds ``level``, to within ``tol`` (bisection: log2(hi / tol) steps; scipy's
    root finders would cost their package's 0.3 s import in every plan)."""
    lo = 0.0
    while hi - lo > 2.0 * tol:
        mid = 0.5 * (lo + hi)
        if cost(mid) > level:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------------------------
# Batches


def batch_bottleneck(kappa, length, params: ForceParams, mask=None, mu_rot=None,
                     mu_norot=None, f_c=None) -> np.ndarray:
    """Bottleneck costs of P paths at once: (P, S) curvature and length arrays, base -> tip.

    ``mask`` (P, S) marks real segments (padding is ignored); per-segment tissue arrays are
    optional. Vectorised over paths, one numpy pass per segment column, tip to base.
    """
    kappa = np.asarray(kappa, float)
    length = np.asarray(length, float)
    P, S = kappa.shape
    mask = np.ones((P, S), bool) if mask is None else np.asarray(mask, bool)
    mus = {"rot": params.mu_rot if mu_rot is None else np.asarray(mu_rot, float),
           "norot": params.mu_norot if mu_norot is None else np.asarray(mu_norot, float)}
    fc = params.f_c if f_c is None else np.asarray(f_c, float)
    rot, norot = segment_types(kappa, params)
    types = {"rot": rot & mask, "norot": norot & mask}
    cost = np.zeros(P)
    for track in _tracks(params):
        F_p, _ = params.track(track)
        mu = np.broadcast_to(mus[track], (P, S))
        fcs = np.broadcast_to(fc, (P, S))
        n = np.full(P, F_p)
        started = np.zeros(P, bool)
        for j in range(S - 1, -1, -1):
            started |= types[track][:, j]
            live = started & mask[:, j]
            n_new = proximal_force(n, kappa[:, j], length[:, j], mu[:, j], fcs[:, j])
            n = np.where(live, n_new, n)
            with np.errstate(invalid="ignore"):
                f = np.where(live & (kappa[:, j] > 0.0), kappa[:, j] * n, 0.0)
            np.maximum(cost, f, out=cost)
    return cost
