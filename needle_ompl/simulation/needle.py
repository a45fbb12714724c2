"""The needle that executes a plan: its curvature and bevel angle differ from the commanded.

Per run (all drawn from the run's generator): a curvature factor f ~ N(1, kappa_sd^2) (floored
at 0); per millimetre of insertion a relative noise e_m ~ N(0, kappa_noise^2); the executed
curvature is kappa = commanded (f + e_m), clipped to [0, f kappa_max] (the run's true
kappa_max: a bevel cannot bend more than it does at full offset). Each commanded needle
rotation lands at the commanded bevel angle plus N(0, phi_sd^2), held until the next rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Uncertainty:
    """What differs between plan and execution: relative curvature sd (per run), relative
    per-mm curvature noise, bevel-angle sd (rad) and tip-sensor position sd (mm)."""

    kappa_sd: float = 0.0
    kappa_noise: float = 0.0
    phi_sd: float = 0.0
    sensor_sd: float = 0.0

    def check(self) -> None:
        """One-line InputError naming the option (``--kappa-sd`` for ``kappa_sd``, ...) of the
        first value that is not a number >= 0."""
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError("--" + f.name.replace("_", "-"), "", f"must be a number >= 0, got {v}")


class TrueNeedle:
    """One run's needle (see the module docstring)."""

    def __init__(self, u: Uncertainty, kappa_max: float, max_length: float,
                 rng: np.random.Generator) -> None:
        self.factor = max(0.0, 1.0 + u.kappa_sd * float(rng.standard_normal()))
        self.kappa_max = self.factor * kappa_max
        self.noise = u.kappa_noise * rng.standard_normal(math.ceil(max_length) + 2)
        self.phi_sd = u.phi_sd
        self.rng = rng

    def curvature(self, commanded: float, depth: float) -> float:
        """Executed curvature (1/mm) of a commanded one in the millimetre starting at ``depth``."""
        k = commanded * (self.factor + float(self.noise[int(depth + 1e-9)]))
        return min(max(k, 0.0), self.kappa_max)

    def bevel_error(self) -> float:
        """The error (rad) of one needle rotation."""
        return float(self.rng.normal(0.0, self.phi_sd)) if self.phi_sd > 0.0 else 0.0
