"""The simulated needle and tip sensor that execute a controller's commands (the plant).

:class:`SimulatedNeedle` holds the true tip frame: a command's step runs with the run's true
curvature and bevel angle (:mod:`.needle`; a command at a new bevel angle rotates the needle,
which lands at that angle plus its bevel error), follow-the-leader, so the shaft is the tip's
trace; :meth:`SimulatedNeedle.read` is the tip sensor (:mod:`.sensing`). ``simulate`` and
``needle-ompl virtual-needle`` execute commands with it, so a live run and a simulated one of
the same seed meet the same needle and the same sensor noise.

Generators (:func:`run_streams`): one run's seed gives five, by ``SeedSequence(seed).spawn``:
needle, sensor, replanner (the controller's), off-step readings (a free-running tracker's
readings between steps), faults (an injected fault's draws); the first three are those of
every ``simulate`` run.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..path import NeedlePath
from ..scene import Scene
from .arcs import arc_apply, merged_segments, same_angle
from .controller import Command, Reading
from .needle import TrueNeedle, Uncertainty
from .sensing import SensorNoise, raw_reading


class RunStreams(NamedTuple):
    needle: np.random.Generator
    sensor: np.random.Generator
    replanner: np.random.Generator
    off_step: np.random.Generator
    faults: np.random.Generator


def run_streams(seed: int) -> RunStreams:
    """The five generators of one run (module docstring)."""
    return RunStreams(*(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)))


class SimulatedNeedle:
    """One run's needle from the insertion pose (p0, R0) and its tip sensor."""

    def __init__(self, scene: Scene, p0: np.ndarray, R0: np.ndarray, u: Uncertainty,
                 needle_rng: np.random.Generator, sensor_rng: np.random.Generator) -> None:
        self.u = u
        self.needle = TrueNeedle(u, scene.needle.kappa_max, scene.needle.max_length, needle_rng)
        self.sensor_noise = SensorNoise(sensor_rng)
        self.p0, self.R0 = p0.copy(), R0.copy()
        self.p, self.R = p0.copy(), R0.copy()
        self.depth = 0.0
        self.phi_cmd = self.phi_true = 0.0
        self.executed: list[tuple[float, float, float]] = []

    def turn(self, phi: float) -> None:
        """Rotate the needle to bevel angle ``phi`` (a no-op at the current one)."""
        if not same_angle(phi, self.phi_cmd):
            self.phi_cmd, self.phi_true = phi, phi + self.needle.bevel_error()

    def step_of(self, cmd: Command) -> tuple[float, float]:
        """(true curvature, length) of ``cmd``'s step from here (length 0: nothing to do)."""
        ell = cmd.depth - self.depth
        return (self.needle.curvature(cmd.kappa, self.depth), ell) if ell > 0.0 else (0.0, 0.0)

    def pose_within(self, kappa: float, length: float) -> tuple[np.ndarray, np.ndarray]:
        """The tip frame ``length`` mm into a step of true curvature ``kappa`` from here."""
        return arc_apply(self.p, self.R, kappa, self.phi_true, length)

    def execute(self, cmd: Command) -> None:
        """Turn to the command's bevel angle and advance to its depth (never back)."""
        self.turn(cmd.phi)
        k_true, ell = self.step_of(cmd)
        if ell <= 0.0:
            return
        self.p, self.R = self.pose_within(k_true, ell)
        self.executed.append((k_true, self.phi_true, ell))
        self.depth = cmd.depth

    def read(self, pose: tuple[np.ndarray, np.ndarray] | None = None,
             noise: SensorNoise | None = None) -> Reading:
        """One raw sensor reading (float64, as the sensor sees it) of the tip, or of ``pose``;
        its draws from ``noise`` when given, else from the run's sensor stream."""
        p, R = pose if pose is not None else (self.p, self.R)
        return raw_reading(p, R, self.u.sensor_sd, (noise or self.sensor_noise).next())

    @property
    def factor(self) -> float:
        return self.needle.factor

    @property
    def kappa_max(self) -> float:
        return self.needle.kappa_max

    def path(self) -> NeedlePath:
        """The executed shaft (true segments, base -> tip)."""
        steps = np.array(self.executed).reshape(-1, 3)
        return NeedlePath(*merged_segments(steps[:, 0], steps[:, 1], steps[:, 2]), self.p0, self.R0)


def reading_matrix(reading: Reading, R: np.ndarray) -> np.ndarray:
    """A 4x4 tip frame carrying ``reading``: translation its position, z column exactly its
    tangent, x the tip's x axis made orthogonal to it (a 5-DOF sensor gives no roll)."""
    p, t = reading
    x = R[:, 0] - float(R[:, 0] @ t) * t
    x = x / math.sqrt(float(x @ x))
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(t, x), t, p
    return m
