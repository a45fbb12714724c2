"""Which tip readings the controller may use: :class:`ReadingGate`.

A reading is rejected, with its reason, when its frame is not a rigid transform (NaN/inf, the
rotation not orthonormal or its determinant not 1, within ``RIGID_TOLERANCE``), when it is older
than the last accepted one (header time stamps, when the sender gives them), or when it is a
jump the needle cannot make: farther from the last accepted reading than the advance commanded
since then plus ``JUMP_SD`` sd of the distance between two readings of one point (the sensor's
sd per axis times sqrt(6): both readings are noisy, in three axes; ``JUMP_FLOOR`` mm at least,
for float32 and a noise-free sensor). A reading of a needle that moved as commanded passes with
probability 1 - 1e-15 or so; a 20 mm jump under 0.3 mm noise does not. Before the first step
the reference is the insertion point, with ``START_SLACK`` mm more for the registration's
error.
"""

from __future__ import annotations

import math

import numpy as np

RIGID_TOLERANCE = 1e-3
JUMP_SD = 5.0
JUMP_FLOOR = 0.05
START_SLACK = 2.0


def rigid_problem(matrix: np.ndarray) -> str | None:
    """Why a 4x4 is not a rigid transform, or None (in floats: a reading's check is on the path
    from reading to command)."""
    (a, b, c, x), (d, e, f, y), (g, h, i, z) = matrix[:3].tolist()
    if not all(math.isfinite(v) for v in (a, b, c, d, e, f, g, h, i, x, y, z)):
        return "not finite"
    cols = ((a, d, g), (b, e, h), (c, f, i))
    for j in range(3):
        for k in range(j, 3):
            dot = sum(p * q for p, q in zip(cols[j], cols[k], strict=True))
            if abs(dot - (1.0 if j == k else 0.0)) > RIGID_TOLERANCE:
                return "rotation not orthonormal"
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det - 1.0) > RIGID_TOLERANCE:
        return "rotation determinant not 1"
    return None


class ReadingGate:
    """The checks above against the last accepted reading (``start``: the insertion point)."""

    def __init__(self, start: np.ndarray, sensor_sd: float) -> None:
        self.last = start.copy()
        self.last_stamp = 0.0
        self.slack = START_SLACK
        self.sensor_sd = sensor_sd

    def problem(self, matrix: np.ndarray, position: np.ndarray, stamp: float, advance: float) -> str | None:
        """Why the reading (its frame ``matrix`` as sent, ``position`` in RAS, header ``stamp``) is
        rejected, given ``advance`` mm commanded since the last accepted one; None: accepted."""
        bad = rigid_problem(matrix)
        if bad is not None:
            return bad
        if stamp and self.last_stamp and stamp < self.last_stamp:
            return "older than the last reading"
        allowed = advance + self.slack + max(JUMP_SD * math.sqrt(6.0) * self.sensor_sd, JUMP_FLOOR)
        moved = float(np.linalg.norm(position - self.last))
        if not math.isfinite(moved) or moved > allowed:
            where = "the insertion point" if self.slack else "the last reading"
            return f"a jump of {moved:.2f} mm from {where} (at most {allowed:.2f})"
        return None

    def accept(self, position: np.ndarray, stamp: float) -> None:
        self.last, self.slack = position.copy(), 0.0
        if stamp:
            self.last_stamp = stamp
