"""Synthetic gel-phantom bench: insertion runs generated from known force-model parameters.

**The data are synthetic.** Every run is marked ``"synthetic": true`` and carries its hidden
truth in ``metadata``; nothing here is a measurement. The protocol follows the paper's
physical experiment:

- 150 mm commanded insertions at 5 mm/s, stopped when the needle shears;
- a first straight, rotating piece of 10-100 mm, then 1-3 pieces (each >= 5 mm) that are
  non-rotating (curvature kappa_max), rotating (straight) or duty-cycled at 70-95 % (about
  19 runs in 35 hold one duty-cycled piece); the first of them is curved;
- the needle's true kappa_max drawn per run from N(0.020, 0.003) /mm (the file keeps the
  nominal one; the commanded curvature is duty_fraction * nominal kappa_max, and about 13
  runs in 35 get the true curvature as ``labelled_curvature``);
- 2 rev/s rotation; duty cycling spins one revolution per cycle (period 0.5 s / (1 - duty),
  random phase) and the rotation velocity over time is written as a step series;
- the shaft uses the parameter set of the instantaneous rotation state (so the insertion
  force jumps when rotation stops); the segment keeps its mean curvature in both phases, as
  the model assumes;
- an 11 Hz force sensor (random phase) with Gaussian noise of ``force_noise`` mN;
- shearing at the first moment the current shape's peak f_perp (``force.shape_cost`` with the
  instantaneous set) exceeds a per-run threshold f_shear * exp(threshold_sd * N(0, 1)); the
  labelled depth adds N(0, label_sd) mm, and the run says so (``shear_depth_sd``). Runs that
  never reach it are labelled null;
- optionally (``zigzag``, a share of the runs) the needle is steered in steps: after the first
  straight piece, non-rotating and rotating pieces of ``min_piece`` to 3 ``min_piece`` mm
  alternate to the end.

The peak jumps where the instantaneous set changes (every n along the shaft follows the tip's
F_p): at the start of a piece of the other rotation state and at every rotation switch inside
a duty-cycled piece. A run's metadata says where it sheared (``true_shear_at``: ``"segment
join"`` or ``"rotation switch"`` when the threshold lies inside such a jump, ``"smooth"`` when
the peak crossed it continuously), and the manifest counts them.

Every random choice comes from ``seed`` (one child seed per run), so a bench is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .. import force
from ..errors import InputError
from ..params import ForceParams
from .rundata import DEFAULT_ROTATION_THRESHOLD, MANIFEST_FORMAT, Run, Segment

SYNTHETIC_NOTE = "SYNTHETIC data from needle-ompl bench-data (known parameters), not measurements"


@dataclass(frozen=True)
class BenchConfig:
    """Protocol and noise settings (mm, mm/s, Hz, rev/s, mN, relative sd for the threshold)."""

    length: float = 150.0
    speed: float = 5.0
    rate: float = 11.0
    first_straight: tuple[float, float] = (10.0, 100.0)
    duty_range: tuple[float, float] = (0.70, 0.95)
    duty_probability: float = 19 / 35
    kappa_sd: float = 0.003
    force_noise: float = 5.0
    threshold_sd: float = 0.05
    label_sd: float = 0.5
    rotation_speed: float = 2.0
    curvature_label_fraction: float = 13 / 35
    min_piece: float = 5.0
    zigzag: float = 0.0

    def check(self) -> None:
        if not 0.0 <= self.zigzag <= 1.0:
            raise InputError("--zigzag", "", f"must be a share in [0, 1], got {self.zigzag}")
        for names, strict in ((("length", "speed", "rate", "rotation_speed", "min_piece"), True),
                              (("kappa_sd", "force_noise", "threshold_sd", "label_sd"), False)):
            for name in names:
                x = getattr(self, name)
                if not (math.isfinite(x) and (x > 0 if strict else x >= 0)):
                    sign = ">" if strict else ">="
                    raise InputError(f"--{name.replace('_', '-')}", "", f"must be {sign} 0, got {x}")
        lo, hi = self.first_straight
        if not (0 < lo <= hi and hi + 3 * self.min_piece <= self.length):
            raise InputError("--length", "", f"{self.length:g} mm leaves no room after a {hi:g} mm piece")


def _pieces(rng: np.random.Generator, cfg: BenchConfig) -> list[tuple[float, str, float]]:
    """(length, rotation, duty_fraction) base -> tip."""
    if cfg.zigzag > 0.0 and rng.random() < cfg.zigzag:
        return _zigzag(rng, cfg)
    first = rng.uniform(*cfg.first_straight)
    m = int(rng.integers(1, 4))
    rest = cfg.length - first
    lengths = cfg.min_piece + (rest - m * cfg.min_piece) * rng.dirichlet(np.ones(m))
    duty_at = int(rng.integers(m)) if rng.random() < cfg.duty_probability else -1
    out = [(first, "rotating", 0.0)]
    for k in range(m):
        if k == duty_at:
            out.append((float(lengths[k]), "duty-cycled", float(rng.uniform(*cfg.duty_range))))
        elif k == 0 or out[-1][1] == "rotating":
            out.append((float(lengths[k]), "non-rotating", 1.0))
        else:
            kind = str(rng.choice(["rotating", "non-rotating"]))
            out.append((float(lengths[k]), kind, 0.0 if kind == "rotating" else 1.0))
    return out


def _zigzag(rng: np.random.Generator, cfg: BenchConfig) -> list[tuple[float, str, float]]:
    """A first straight piece, then non-rotating and rotating pieces of min_piece to 3 min_piece
    mm in turn; a remainder shorter than min_piece joins the last piece."""
    out = [(rng.uniform(*cfg.first_straight), "rotating", 0.0)]
    done = out[0][0]
    while done < cfg.length:
        piece = float(rng.uniform(cfg.min_piece, 3.0 * cfg.min_piece))
        if cfg.length - done - piece < cfg.min_piece:
            piece = cfg.length - done
        curved = len(out) % 2 == 1
        out.append((piece, "non-rotating" if curved else "rotating", 1.0 if curved else 0.0))
        done += piece
    return out


def _phases(rng: np.random.Generator, pieces, cfg: BenchConfig) -> list[tuple[float, float, bool]]:
    """Rotation phases (t0, t1, rotating) covering the whole commanded insertion, merged."""
    raw: list[tuple[float, float, bool]] = []
    s0 = 0.0
    spin = 1.0 / cfg.rotation_speed
    for length, kind, duty in pieces:
        t0, t1 = s0 / cfg.speed, (s0 + length) / cfg.speed
        if kind != "duty-cycled":
            raw.append((t0, t1, kind == "rotating"))
        else:
            period = spin / (1.0 - duty)
            c = t0 - rng.uniform(0.0, period)
            while c < t1:
                for a, b, on in ((c, c + spin, True), (c + spin, c + period, False)):
                    a, b = max(a, t0), min(b, t1)
                    if b > a:
                        raw.append((a, b, on))
                c += period
        s0 += length
    merged = [raw[0]]
    for a, b, on in raw[1:]:
        if on == merged[-1][2]:
            merged[-1] = (merged[-1][0], b, on)
        else:
            merged.append((a, b, on))
    return merged


def _split(seg_k: np.ndarray, seg_l: np.ndarray, phases, speed: float):
    """Curvature, length and rotating flag of the pieces where both segment and phase are fixed."""
    cuts = np.unique(np.concatenate([[0.0], np.cumsum(seg_l), [p[1] * speed for p in phases]]))
    cuts = cuts[cuts <= seg_l.sum() + 1e-9]
    mids = 0.5 * (cuts[:-1] + cuts[1:])
    seg = np.minimum(np.searchsorted(np.cumsum(seg_l), mids), seg_l.size - 1)
    ends = np.array([p[1] for p in phases]) * speed
    rot = np.array([p[2] for p in phases])[np.minimum(np.searchsorted(ends, mids), len(phases) - 1)]
    return seg_k[seg], np.diff(cuts), rot


def _shear(kap, lens, rot, params: ForceParams, threshold: float, joins: np.ndarray
           ) -> tuple[float | None, str | None]:
    """First depth where the shape's peak f_perp, instantaneous set, exceeds ``threshold``, and
    how: ``"segment join"`` / ``"rotation switch"`` (it jumps over it where a piece starts at a
    commanded join / inside a segment), ``"smooth"``; (None, None) if it never does."""
    from scipy.optimize import brentq

    sets = {True: params.track("rot"), False: params.track("norot")}
    start = 0.0
    for p in range(kap.size):
        F, mu = sets[bool(rot[p])]
        one = ForceParams.single(params.kappa_max, F, mu, params.f_c)

        def cost(u: float, p: int = p, one: ForceParams = one) -> float:
            ell = lens[: p + 1].copy()
            ell[-1] = u
            return force.shape_cost(kap[: p + 1], ell, one) - threshold

        if cost(0.0) > 0:
            if p == 0:
                return start, "smooth"
            at_join = bool(np.any(np.abs(joins - start) <= 1e-6))
            return start, "segment join" if at_join else "rotation switch"
        if cost(float(lens[p])) > 0:
            return start + brentq(cost, 0.0, float(lens[p]), xtol=1e-10), "smooth"
        start += float(lens[p])
    return None, None


def simulate_run(params: ForceParams, cfg: BenchConfig, rng: np.random.Generator, name: str,
                 meta: dict | None = None) -> Run:
    """One synthetic run (see the module docstring for the protocol)."""
    kmax = params.kappa_max
    pieces = _pieces(rng, cfg)
    k_true = max(rng.normal(kmax, cfg.kappa_sd), 0.25 * kmax)
    duty = np.array([p[2] for p in pieces])
    seg_l = np.array([p[0] for p in pieces])
    phases = _phases(rng, pieces, cfg)
    threshold = float(params.f_shear * math.exp(cfg.threshold_sd * rng.normal()))
    pk, pl, prot = _split(duty * k_true, seg_l, phases, cfg.speed)
    true_depth, how = _shear(pk, pl, prot, params, threshold, np.cumsum(seg_l)[:-1])
    stop = cfg.length if true_depth is None else true_depth
    t = rng.uniform(0.0, 1.0 / cfg.rate) + np.arange(int(stop / cfg.speed * cfg.rate) + 2) / cfg.rate
    t = t[t * cfg.speed <= stop]
    starts = np.array([p[0] for p in phases])
    rot_t = np.array([bool(phases[i][2]) for i in np.clip(np.searchsorted(starts, t, "right") - 1, 0, None)])
    f_ins = np.empty(t.size)
    for i, (ti, on) in enumerate(zip(t, rot_t, strict=True)):
        F, mu = params.track("rot" if on else "norot")
        kk, ll = force.prefix(duty * k_true, seg_l, ti * cfg.speed)
        f_ins[i] = force.distal_forces(kk, ll, F, mu, params.f_c)[0]
    f_ins += rng.normal(0.0, cfg.force_noise, t.size) if cfg.force_noise > 0 else 0.0
    label = None
    if true_depth is not None:
        noise = rng.normal(0.0, cfg.label_sd) if cfg.label_sd > 0 else 0.0
        label = float(np.clip(true_depth + noise, 1e-3, cfg.length))
    with_labels = rng.random() < cfg.curvature_label_fraction
    segments = tuple(Segment(float(ell), float(d * kmax), kind, float(d),
                             round(float(d * k_true), 6) if with_labels else None)
                     for ell, kind, d in pieces)
    meta = {"note": SYNTHETIC_NOTE, **(meta or {}), "true_kappa_max": k_true,
            "true_shear_threshold": threshold, "true_shear_depth": true_depth, "true_shear_at": how}
    return Run(name, kmax, cfg.speed, segments, t * cfg.speed, t, f_ins, label,
               starts, np.where([p[2] for p in phases], cfg.rotation_speed, 0.0),
               DEFAULT_ROTATION_THRESHOLD, True, meta,
               shear_depth_sd=None if label is None else cfg.label_sd)


def generate(params: ForceParams, runs: int, seed: int, cfg: BenchConfig | None = None) -> list[Run]:
    """``runs`` synthetic runs named gel_000, gel_001, ... from ``seed``."""
    cfg = cfg or BenchConfig()
    cfg.check()
    if params.f_shear is None:
        raise InputError("--params", "f_shear", "missing (the bench needs the average shearing force)")
    if runs < 1:
        raise InputError("--runs", "", f"must be >= 1, got {runs}")
    children = np.random.SeedSequence(seed).spawn(runs)
    return [simulate_run(params, cfg, np.random.default_rng(c), f"gel_{i:03d}",
                         {"generator": "needle-ompl bench-data", "seed": seed, "index": i})
            for i, c in enumerate(children)]


def manifest(params: ForceParams, runs: list[Run], seed: int, cfg: BenchConfig) -> dict:
    """The bench folder's description (skipped by the run loader)."""
    return {"format": MANIFEST_FORMAT, "version": 1, "synthetic": True, "note": SYNTHETIC_NOTE,
            "seed": seed, "runs": [r.name for r in runs], "params": params.to_dict(),
            "config": asdict(cfg), "sheared": sum(r.shear_depth is not None for r in runs),
            "sheared_at": jump_counts(runs)}


JUMPS = ("segment join", "rotation switch")
"""Where a run shears at a jump of the peak f_perp (``true_shear_at``)."""


def jump_counts(runs: list[Run]) -> dict[str, int]:
    """How many runs sheared smoothly and at each kind of jump (:data:`JUMPS`)."""
    where = [r.metadata.get("true_shear_at") for r in runs]
    return {k: where.count(k) for k in ("smooth", *JUMPS)}
