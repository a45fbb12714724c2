"""Force-model parameters: single- and double-parameter models, the paper's presets, files.

Units: F_p in mN, mu dimensionless, f_c and f_shear in mN/mm, kappa_max in 1/mm.

The single-parameter model uses one (F_p, mu) for the whole insertion. The double-parameter
model uses (F_p,rot, mu_rot) while the tip is in a rotating segment and (F_p,norot, mu_norot)
while it is in a non-rotating one; f_c is shared. A segment is rotating if
kappa <= 0.9 kappa_max and non-rotating if kappa >= 0.1 kappa_max (both in between: duty
cycling).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .errors import InputError
from .validate import mapping, no_unknown_keys, number, require

ROTATING_MAX_FRACTION = 0.9
"""A segment with kappa <= 0.9 kappa_max is (at least partly) rotating."""
NONROTATING_MIN_FRACTION = 0.1
"""A segment with kappa >= 0.1 kappa_max is (at least partly) non-rotating."""


@dataclass(frozen=True)
class ForceParams:
    """Parameters of the shaft-to-tissue force model (both variants in one shape).

    A single-parameter model has ``F_p_rot == F_p_norot`` and ``mu_rot == mu_norot`` and
    ``model == "single"``. ``f_shear`` (mN/mm) is the shearing force, optional: with
    ``f_shear_log_sd`` the median of a log-normal shear threshold, ln F_shear ~
    N(ln f_shear, f_shear_log_sd^2) (:func:`needle_ompl.fitting.shear_probability.p_damage`).
    """

    model: str
    kappa_max: float
    F_p_rot: float
    F_p_norot: float
    mu_rot: float
    mu_norot: float
    f_c: float
    f_shear: float | None = None
    f_shear_log_sd: float | None = None

    def __post_init__(self) -> None:
        check(self, "parameters")

    @classmethod
    def single(
        cls, kappa_max: float, F_p: float, mu: float, f_c: float, f_shear: float | None = None
    ) -> ForceParams:
        return cls("single", kappa_max, F_p, F_p, mu, mu, f_c, f_shear)

    @classmethod
    def double(
        cls,
        kappa_max: float,
        F_p_rot: float,
        F_p_norot: float,
        mu_rot: float,
        mu_norot: float,
        f_c: float,
        f_shear: float | None = None,
    ) -> ForceParams:
        return cls("double", kappa_max, F_p_rot, F_p_norot, mu_rot, mu_norot, f_c, f_shear)

    @property
    def is_single(self) -> bool:
        return self.model == "single"

    @property
    def F_p(self) -> float:
        """The single model's piercing force (the rotating one for a double model)."""
        return self.F_p_rot

    @property
    def mu(self) -> float:
        """The single model's friction coefficient (the rotating one for a double model)."""
        return self.mu_rot

    def track(self, name: str) -> tuple[float, float]:
        """(F_p, mu) of the ``"rot"`` or ``"norot"`` parameter set."""
        if name == "rot":
            return self.F_p_rot, self.mu_rot
        if name == "norot":
            return self.F_p_norot, self.mu_norot
        raise ValueError(f"unknown track {name!r}")

    def scaled(self, factor: float) -> ForceParams:
        """Every force parameter (F_p, f_c, f_shear) times ``factor``; forces scale the same."""
        shear = None if self.f_shear is None else self.f_shear * factor
        return ForceParams(
            self.model,
            self.kappa_max,
            self.F_p_rot * factor,
            self.F_p_norot * factor,
            self.mu_rot,
            self.mu_norot,
            self.f_c * factor,
            shear,
            self.f_shear_log_sd,
        )

    def to_dict(self) -> dict[str, Any]:
        """The parameter-file form (``model`` plus that model's fields)."""
        if self.is_single:
            out: dict[str, Any] = {
                "model": "single",
                "kappa_max": self.kappa_max,
                "F_p": self.F_p_rot,
                "mu": self.mu_rot,
                "f_c": self.f_c,
            }
        else:
            out = {
                "model": "double",
                "kappa_max": self.kappa_max,
                "F_p_rot": self.F_p_rot,
                "F_p_norot": self.F_p_norot,
                "mu_rot": self.mu_rot,
                "mu_norot": self.mu_norot,
                "f_c": self.f_c,
            }
        if self.f_shear is not None:
            out["f_shear"] = self.f_shear
        if self.f_shear_log_sd is not None:
            out["f_shear_log_sd"] = self.f_shear_log_sd
        return out

    def p_damage(self, peak: float) -> float | None:
        """P(the tissue shears | peak f_perp ``peak``): the log-normal CDF with a threshold
        distribution, else 0 or 1 against ``f_shear``; None without ``f_shear``."""
        if self.f_shear is None:
            return None
        if self.f_shear_log_sd is None:
            return float(peak > self.f_shear)
        if peak <= 0.0:
            return 0.0
        z = math.log(peak / self.f_shear) / self.f_shear_log_sd
        return 0.5 * math.erfc(-z / math.sqrt(2.0))


def check(p: ForceParams, source: str) -> None:
    """All values finite; kappa_max > 0; forces, friction and f_c >= 0; f_shear > 0."""
    if p.model not in ("single", "double"):
        raise InputError(source, "model", f"must be 'single' or 'double', got {p.model!r}")
    number(source, "kappa_max", p.kappa_max, minimum=0.0, strict=True)
    names = ("F_p", "F_p", "mu", "mu") if p.is_single else ("F_p_rot", "F_p_norot", "mu_rot", "mu_norot")
    for name, value in zip(names, (p.F_p_rot, p.F_p_norot, p.mu_rot, p.mu_norot), strict=True):
        number(source, name, value, minimum=0.0)
    number(source, "f_c", p.f_c, minimum=0.0)
    if p.f_shear is not None:
        number(source, "f_shear", p.f_shear, minimum=0.0, strict=True)
    if p.f_shear_log_sd is not None:
        number(source, "f_shear_log_sd", p.f_shear_log_sd, minimum=0.0, strict=True)
        if p.f_shear is None:
            raise InputError(source, "f_shear_log_sd", "needs f_shear (the median)")
    if p.is_single and (p.F_p_rot != p.F_p_norot or p.mu_rot != p.mu_norot):
        raise InputError(source, "model", "a single model has one F_p and one mu")


_SINGLE_KEYS = {"model", "kappa_max", "F_p", "mu", "f_c", "f_shear", "f_shear_log_sd", "format", "name"}
_DOUBLE_KEYS = {
    "model", "kappa_max", "F_p_rot", "F_p_norot", "mu_rot", "mu_norot", "f_c", "f_shear",
    "f_shear_log_sd", "format", "name",
}


def from_dict(obj: Any, source: str) -> ForceParams:
    """Parse the parameter-file form; every problem names ``source`` and the field."""
    obj = mapping(source, "", obj)
    model = require(source, obj, "model")
    shear_raw = obj.get("f_shear")
    shear = None if shear_raw is None else number(source, "f_shear", shear_raw, minimum=0.0, strict=True)
    sd_raw = obj.get("f_shear_log_sd")
    log_sd = None if sd_raw is None else number(source, "f_shear_log_sd", sd_raw, minimum=0.0, strict=True)
    kmax = number(source, "kappa_max", require(source, obj, "kappa_max"), minimum=0.0, strict=True)

    def get(key: str) -> float:
        return number(source, key, require(source, obj, key), minimum=0.0)

    if model == "single":
        no_unknown_keys(source, obj, _SINGLE_KEYS)
        return replace(ForceParams.single(kmax, get("F_p"), get("mu"), get("f_c"), shear),
                       f_shear_log_sd=log_sd)
    if model == "double":
        no_unknown_keys(source, obj, _DOUBLE_KEYS)
        return replace(ForceParams.double(kmax, get("F_p_rot"), get("F_p_norot"), get("mu_rot"),
                                          get("mu_norot"), get("f_c"), shear), f_shear_log_sd=log_sd)
    raise InputError(source, "model", f"must be 'single' or 'double', got {model!r}")


def _shared_f_c(mu_rot: float, mu_norot: float, prod_rot: float, prod_norot: float) -> float:
    """The one f_c that best explains both printed mu*f_c products (geometric mean)."""
    return math.sqrt((prod_rot / mu_rot) * (prod_norot / mu_norot))


KAPPA_MAX_PAPER = 0.02
"""kappa_max (1/mm) used throughout the paper."""

PRESETS: dict[str, ForceParams] = {
    "force-single": ForceParams.single(KAPPA_MAX_PAPER, 122.0, 0.0371, 9.48 / 0.0371, 13.2),
    "force-double": ForceParams.double(
        KAPPA_MAX_PAPER, 123.5, 123.5, 0.000258, 0.000276,
        _shared_f_c(0.000258, 0.000276, 9.27, 9.98), 13.1,
    ),
    "shear-single": ForceParams.single(KAPPA_MAX_PAPER, 438.5, 0.287, 4.99 / 0.287, 17.6),
    "shear-double": ForceParams.double(
        KAPPA_MAX_PAPER, 82.8, 171.4, 0.232, 0.248, _shared_f_c(0.232, 0.248, 11.07, 11.83), 17.6,
    ),
}
"""The paper's Table 1 fits; f_c derived from the printed mu*f_c products."""

DEFAULT_PRESET = "shear-double"
"""The model the paper plans with."""


def resolve(spec: str | Mapping[str, Any] | ForceParams, source: str = "params") -> ForceParams:
    """A preset name, a parameter-file path, a parameter object, or ForceParams itself."""
    if isinstance(spec, ForceParams):
        return spec
    if isinstance(spec, Mapping):
        return from_dict(spec, source)
    if not isinstance(spec, str):
        raise InputError(source, "", f"expected a preset name or parameter object, got {spec!r}")
    if spec in PRESETS:
        return PRESETS[spec]
    path = Path(spec)
    if path.suffix.lower() == ".json" or path.exists():
        return load(path)
    raise InputError(source, "", f"unknown preset {spec!r} (known: {', '.join(PRESETS)})")


def load(path: str | Path) -> ForceParams:
    """Read a parameter file (JSON)."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(str(path), "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), "", f"cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(str(path), "", f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return from_dict(obj, str(path))
