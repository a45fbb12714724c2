"""``needle-ompl virtual-needle``: the simulated needle and tracker behind OpenIGTLink
(:class:`VirtualNeedle`).

It executes ``NeedleCommand`` as a robot would (:mod:`.payloads`: a command whose seq is above
the last executed one moves the needle to its depth at ``speed`` mm/s; ``hold`` stops it where
it is) with the project's simulated needle (:class:`needle_ompl.simulation.plant.SimulatedNeedle`),
reports ``NeedleState`` (on reaching, on a hold, on every new connection), and streams the tip
as ``NeedleTipToReference`` (z the needle's axis; the reading's tangent exactly, x the tip's x
made orthogonal to it) as a tracker would:

- free-running: every 1 / ``rate`` s, the tip where it is at that moment (mid-step while moving);
- ``lockstep``: one reading after each executed step (the sensor's draws of ``simulate``'s run
  of the same seed: commands at once, readings where the simulator reads) and one after each
  hold; no motion time. With the same seed, ``steer`` against it equals ``simulate``.

Faults on request (:class:`Faults`): readings stop for ``drop_for`` s from ``drop_after`` mm;
each reading NaN with probability ``nan_rate``; one reading ``jump`` mm off (a random
direction) at ``jump_at`` mm; the connection dropped once at ``disconnect_at`` mm; every message
out ``latency`` s late. Readings off the step (the first one, free-running ones, those after
holds) and the faults draw from their own generators, so a run's step readings stay those of
the seed.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import numpy as np

from ..simulation.controller import Command
from ..simulation.plant import RunStreams, SimulatedNeedle, reading_matrix, run_streams
from ..simulation.sensing import SensorNoise
from . import devices
from .codec import Received
from .connection import Link
from .messages import Message, String, Transform
from .payloads import NeedleCommand, NeedleState


@dataclass(frozen=True)
class Faults:
    drop_after: float | None = None
    drop_for: float = 0.5
    nan_rate: float = 0.0
    jump_at: float | None = None
    jump: float = 20.0
    disconnect_at: float | None = None
    latency: float = 0.0


class VirtualNeedle:
    """One needle on ``link`` (module docstring); :meth:`serve` until the controller reports
    done or aborted, the link closes, or Ctrl-C."""

    def __init__(self, needle: SimulatedNeedle, streams: RunStreams, link: Link, *, rate: float = 40.0,
                 speed: float = 5.0, lockstep: bool = False, faults: Faults = Faults(),
                 tip_device: str = devices.TIP) -> None:
        self.needle, self.link = needle, link
        self.rate, self.speed, self.lockstep, self.faults = rate, speed, lockstep, faults
        self.tip_device = tip_device
        self.off_step = SensorNoise(streams.off_step)
        self.fault_rng = streams.faults
        self.last_seq = 0
        self.motion: tuple[Command, float, float, float] | None = None
        """(command, true curvature, length, start time) of the step under way."""
        self.holding = False
        self.drop_until: float | None = None
        self.jumped = self.disconnected = False
        self.final: str | None = None
        self.readings = 0
        self.needle.pose_within(0.0, 0.0)  # load the compiled arc kernel before the first command

    @classmethod
    def at(cls, scene, p0: np.ndarray, R0: np.ndarray, u, seed: int, link: Link, **options) -> VirtualNeedle:
        """The needle of run seed ``seed`` (:func:`needle_ompl.simulation.plant.run_streams`) at the
        insertion pose (p0, R0) of ``scene``, under the noise ``u``."""
        streams = run_streams(seed)
        needle = SimulatedNeedle(scene, p0, R0, u, streams.needle, streams.sensor)
        return cls(needle, streams, link, **options)

    # -- output --------------------------------------------------------------------------------
    def _send(self, *messages: Message) -> None:
        if self.faults.latency > 0.0:
            time.sleep(self.faults.latency)
        self.link.send(*messages)

    def _state(self, state: str, stamp: float | None = None) -> String:
        """``NeedleState`` now; ``stamp``: that of the reading sent with it (no later)."""
        return String(devices.ROBOT_STATE, NeedleState(self.last_seq, self.needle.depth, state).to_json(),
                      stamp if stamp is not None else time.time())

    def _reading(self, on_step: bool) -> Transform | None:
        """The tip reading now (None while readings are dropped)."""
        now = time.monotonic()
        f = self.faults
        if f.drop_after is not None and self.drop_until is None and self._depth_now() >= f.drop_after:
            self.drop_until = now + f.drop_for
        if self.drop_until is not None and now < self.drop_until:
            return None
        pose = self._pose_now()
        m = reading_matrix(self.needle.read(pose, None if on_step else self.off_step), pose[1])
        if f.jump_at is not None and not self.jumped and self._depth_now() >= f.jump_at:
            self.jumped = True
            d = self.fault_rng.standard_normal(3)
            m[:3, 3] += f.jump * d / np.linalg.norm(d)
        if f.nan_rate > 0.0 and self.fault_rng.random() < f.nan_rate:
            m[:3, :] = math.nan
        self.readings += 1
        return Transform(self.tip_device, m, time.time())

    def _send_reading(self, on_step: bool, state: str | None = None) -> None:
        """A reading, after a ``NeedleState`` of ``state`` stamped with it when given."""
        r = self._reading(on_step)
        before = [] if state is None else [self._state(state, None if r is None else r.timestamp)]
        self._send(*before, *([] if r is None else [r]))

    # -- motion --------------------------------------------------------------------------------
    def _depth_now(self) -> float:
        if self.motion is None:
            return self.needle.depth
        _, _, ell, t0 = self.motion
        return self.needle.depth + min(ell, self.speed * (time.monotonic() - t0))

    def _pose_now(self) -> tuple[np.ndarray, np.ndarray]:
        if self.motion is None:
            return self.needle.p, self.needle.R
        _, k, ell, t0 = self.motion
        return self.needle.pose_within(k, min(ell, self.speed * (time.monotonic() - t0)))

    def _stop(self) -> None:
        """End the step under way where the tip is now."""
        if self.motion is None:
            return
        cmd, k, ell, t0 = self.motion
        s = min(ell, self.speed * (time.monotonic() - t0))
        self.motion = None
        if s >= ell:
            self.needle.execute(cmd)
        elif s > 0.0:
            self.needle.execute(Command(cmd.seq, self.needle.depth + s, cmd.kappa, cmd.phi))

    def _on_command(self, cmd: NeedleCommand) -> None:
        if cmd.seq <= self.last_seq:
            return  # stale or repeated: never moves the needle
        self.last_seq = cmd.seq
        if cmd.hold:
            self._stop()
            self.holding = True
            if self.lockstep:
                self._send_reading(False, "holding")
            else:
                self._send(self._state("holding"))
            return
        self.holding = False
        self._stop()
        step = Command(cmd.seq, cmd.depth, cmd.curvature, cmd.bevel)
        if self.lockstep:
            before = self.needle.depth
            self.needle.execute(step)
            self._send_reading(self.needle.depth > before, "reached")  # a step's reading: the sensor's
            self._after_step()
            return
        self.needle.turn(step.phi)
        k, ell = self.needle.step_of(step)
        if ell <= 0.0:
            self._send(self._state("reached"))
            return
        self.motion = (step, k, ell, time.monotonic())
        self._send(self._state("moving"))

    def _after_step(self) -> None:
        f = self.faults
        if f.disconnect_at is not None and not self.disconnected and self.needle.depth >= f.disconnect_at:
            self.disconnected = True
            self.link.drop()

    # -- the loop ------------------------------------------------------------------------------
    def serve(self, until: float | None = None) -> str | None:
        """Run until the controller's final status (returned: done / aborted), the link's end,
        or ``until`` (monotonic s)."""
        period = 1.0 / self.rate
        next_tick = time.monotonic()
        seen_connects = 0
        while self.final is None:
            now = time.monotonic()
            if until is not None and now >= until:
                break
            if self.link.stats().connects != seen_connects and self.link.connected:
                seen_connects = self.link.stats().connects
                self._send_reading(False, "holding" if self.holding else "reached")
            wait = 0.05 if self.lockstep else max(0.0, next_tick - now)
            if self.motion is not None:
                _, _, ell, t0 = self.motion
                wait = min(wait, max(0.0, t0 + ell / self.speed - now))
            item = self.link.receive(wait)
            if item is None and self.link.inbox.closed:
                break
            if item is not None:
                self._handle(item)
            if self.motion is not None:
                _, _, ell, t0 = self.motion
                if time.monotonic() >= t0 + ell / self.speed:
                    self._stop()
                    self._send(self._state("reached"))
                    self._after_step()
            if not self.lockstep and time.monotonic() >= next_tick:
                self._send_reading(False)
                next_tick += period
                if next_tick < time.monotonic():
                    next_tick = time.monotonic() + period
        return self.final

    def _handle(self, item: Received) -> None:
        m, device = item.message, item.header.device
        if not isinstance(m, String):
            return
        try:
            if device == devices.COMMAND:
                self._on_command(NeedleCommand.from_json(m.text))
            elif device == devices.STATUS:
                state = json.loads(m.text).get("state")
                if state in ("done", "aborted"):
                    self._stop()
                    self.final = state
        except (ValueError, AttributeError):
            return
