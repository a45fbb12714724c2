"""``needle-ompl steer``'s loop: the controller (:class:`needle_ompl.simulation.controller.Controller`)
on a live OpenIGTLink stream (:class:`Session`).

Per step: the controller's next command goes out (``NeedleCommand``, after the safety checks
below); the robot confirms it (``NeedleState`` at the commanded depth); the first accepted tip
reading after that (:class:`.reading_gate.ReadingGate`, arrived after the confirmation or stamped
no earlier) is the step's reading, taken to the scene by the registration and as the
simulator's sensor gives it (float32, :func:`needle_ompl.simulation.sensing.as_received`); the
controller observes it; the predicted tip, the remaining plan and the status go out.

Faults, never an unsafe command:
- no accepted reading for ``tracking_timeout`` s, or ``REJECTS_TO_HOLD`` rejected in a row:
  ``hold`` (stop, stay) until a reading is accepted; the step is then asked again (a new seq,
  the same absolute depth) and the controller replans from that fresh reading;
- a connection lost: the link dials again with backoff (or waits for the peer); commands sent
  meanwhile are refused, never queued; when the robot reports back short of the step, the step
  is sent again with a new seq;
- a step the controller finds unsafe (past the plan's length plus its extension, or its
  predicted shaft crossing an obstacle: the controller stops, as it does in ``simulate``):
  ``aborted`` with the reason, a final ``hold``;
- Ctrl-C: a final ``hold``, ``aborted`` ("interrupted"); the record is kept (:mod:`.record`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from ..simulation.controller import Command, Controller
from ..simulation.sensing import as_received
from . import devices
from .codec import Received
from .connection import Link
from .messages import Points, String, Transform
from .payloads import NeedleCommand, NeedleState
from .reading_gate import ReadingGate
from .record import Record
from .status import Predictor, remaining_polydata

REJECTS_TO_HOLD = 3
"""Readings rejected in a row that make the controller hold."""


@dataclass(frozen=True)
class SteerOptions:
    tip_device: str = devices.TIP
    tracking_timeout: float = 0.25
    target_tolerance: float = 2.0
    """mm: the insertion is done when it ends with the estimate this close to the target."""
    registration: np.ndarray = field(default_factory=lambda: np.eye(4))
    target_device: str | None = None
    """POINT (its first point) or TRANSFORM (its translation) of a moving target, RAS mm."""


@dataclass
class Outcome:
    state: str
    reason: str
    holds: int = 0
    rejected: dict[str, int] = field(default_factory=dict)


class Session:
    """One live insertion (module docstring). ``tracker`` and ``robot`` may be one link; their
    messages come through one inbox."""

    def __init__(self, controller: Controller, tracker: Link, robot: Link, options: SteerOptions,
                 record: Record) -> None:
        self.ctl = controller
        self.tracker, self.robot = tracker, robot
        self.links = [tracker] if robot is tracker else [tracker, robot]
        self.opt = options
        self.record = record
        self.gate = ReadingGate(controller.plan.start_position, controller.u.sensor_sd)
        self.gate_depth = 0.0
        self.seq = 0
        self.robot_state: NeedleState | None = None
        self.holding = False
        self.holds = 0
        self.rejected: dict[str, int] = {}
        self.in_a_row = 0
        self.last_accepted = time.monotonic()
        self.state_item: Received | None = None
        self.reached: Received | None = None
        self.observed: dict | None = None
        """The last step's observation, recorded after the next command went out."""
        self.predictor = Predictor(controller)

    # -- the loop ------------------------------------------------------------------------------
    def run(self) -> Outcome:
        """Step until the controller is done, the run aborts, or Ctrl-C. What a step's reading
        changed (the record's observe event, the status and the remaining plan) goes out after
        the next command, so that nothing but the controller stands between reading and command."""
        try:
            self._first_reading()
            reading_at: float | None = None
            while True:
                cmd = self.ctl.command()
                if cmd is None:
                    stopped = self.ctl.stopped
                    return self._end() if stopped is None else self._finish("aborted", stopped)
                self._send_step(cmd, reading_at)
                self._observed()
                self._wait_reached(cmd)
                reading, received, fresh = self._step_reading(cmd)
                reading_at = received.monotonic
                replans = len(self.ctl.replans)
                self.ctl.observe(reading, fresh=fresh)
                replan = self.ctl.replans[-1] if len(self.ctl.replans) > replans else None
                self.observed = {
                    "depth": self.ctl.depth, "reading": [*reading[0], *reading[1]], "fresh": fresh,
                    "estimate": [*self.ctl.pb, *self.ctl.Rb.ravel()], "factor": self.ctl.factor,
                    "replan": None if replan is None else {"outcome": replan.outcome, "time": replan.time}}
        except KeyboardInterrupt:
            return self._finish("aborted", "interrupted")

    def _observed(self) -> None:
        """Record the last step's observation and send what it changed."""
        if self.observed is not None:
            self.record.event("observe", **self.observed)
            self.observed = None
            self._report("running", "")

    def _first_reading(self) -> None:
        """Wait for a reading at the insertion point before the first advance."""
        self._step_reading(None)

    def _end(self) -> Outcome:
        err = float(np.linalg.norm(self.ctl.target - self.ctl.pb))
        if err <= self.opt.target_tolerance:
            return self._finish("done", f"the estimate reached the target ({err:.2f} mm)")
        return self._finish("aborted", f"the plan ended {err:.2f} mm from the target by the estimate "
                            f"(tolerance {self.opt.target_tolerance:g} mm)")

    def _finish(self, state: str, reason: str) -> Outcome:
        self._send_hold(reason)
        if self.observed is not None:
            self.record.event("observe", **self.observed)
        self._report(state, reason)
        return Outcome(state, reason, self.holds, dict(self.rejected))

    # -- commands ------------------------------------------------------------------------------
    def _send(self, link: Link, *messages) -> bool:
        ok = link.send(*messages)
        for m in messages:
            self.record.message("out", m, sent=ok)
        return ok

    def _send_step(self, cmd: Command, reading_at: float | None) -> None:
        self.seq += 1
        self.holding = False
        msg = String(devices.COMMAND, NeedleCommand(self.seq, cmd.depth, cmd.phi, cmd.kappa).to_json())
        now = time.monotonic()  # handed to the link (transport is measured from here)
        ok = self._send(self.robot, msg)
        self.record.event("command", seq=self.seq, step=cmd.seq, depth=cmd.depth, kappa=cmd.kappa,
                          phi=cmd.phi, sent=ok,
                          sense_to_command=None if reading_at is None else now - reading_at)

    def _send_hold(self, reason: str) -> None:
        self.seq += 1
        depth = self.robot_state.depth if self.robot_state is not None else self.ctl.depth
        msg = String(devices.COMMAND, NeedleCommand(self.seq, depth, self.ctl.phi_cmd, 0.0, True).to_json())
        self._send(self.robot, msg)
        self.record.event("hold", seq=self.seq, depth=depth, reason=reason)

    def _hold(self, reason: str) -> None:
        if not self.holding:
            self.holds += 1
        self.holding = True
        self._send_hold(reason)
        self._report("hold", reason)

    # -- waiting -------------------------------------------------------------------------------
    def _next(self, timeout: float) -> Received | None:
        item = self.tracker.receive(timeout)
        if item is not None:
            self.record.message("in", item.message, received=item)
            if item.header.device == self.opt.target_device:
                self._target(item)
            elif isinstance(item.message, String) and item.header.device == devices.ROBOT_STATE:
                try:
                    self.robot_state = NeedleState.from_json(item.message.text)
                    self.state_item = item
                except ValueError as e:
                    self.record.event("skipped", reason=str(e))
        return item

    def _target(self, item: Received) -> None:
        m = item.message
        if isinstance(m, Points) and m.points:
            p = np.array(m.points[0].position, float)
        elif isinstance(m, Transform):
            p = m.matrix[:3, 3].copy()
        else:
            self.record.event("skipped", reason=f"target {item.header.device!r} is not a POINT or TRANSFORM")
            return
        if not np.all(np.isfinite(p)):
            self.record.event("skipped", reason="target position not finite")
            return
        self.ctl.move_target(p)
        self.record.event("target", position=p)

    def _is_tip(self, item: Received | None) -> bool:
        return (item is not None and isinstance(item.message, Transform)
                and item.header.device == self.opt.tip_device)

    def _lost(self) -> bool:
        return time.monotonic() - self.last_accepted > self.opt.tracking_timeout

    def _wait_reached(self, cmd: Command) -> None:
        """Until the robot reports the step's depth. Holds when tracking is lost (the step is
        asked again, a new seq, when readings return); asks again when the robot reports idle
        short of it without having taken the latest command (a reconnection)."""
        while True:
            s = self.robot_state
            if s is not None and not self.holding and s.state != "moving" and s.depth >= cmd.depth - 1e-6:
                self.reached = self.state_item
                return
            item = self._next(self.opt.tracking_timeout)
            if self._is_tip(item):
                if self._check(item, cmd.depth, accept=False) is not None and self.holding:
                    self._send_step(cmd, None)
                continue
            s = self.robot_state
            if item is not None and s is not None and item is self.state_item and not self.holding \
                    and s.state != "moving" and s.depth < cmd.depth - 1e-6 and s.seq < self.seq:
                self._send_step(cmd, None)
            if self._lost() and not self.holding:
                self._hold(f"no tip reading for {self.opt.tracking_timeout:g} s")

    def _step_reading(self, cmd: Command | None):
        """The first accepted reading decoded after the step was reached (or stamped no earlier
        than the robot's report; ``cmd`` None: any, at the insertion point); holds on lost
        tracking and on readings rejected in a row."""
        depth = 0.0 if cmd is None else cmd.depth
        since = self.reached.monotonic if cmd is not None else 0.0
        since_stamp = self.reached.header.timestamp if cmd is not None else 0.0
        held = False
        waited_from = time.monotonic()
        while True:
            item = self._next(self.opt.tracking_timeout)
            now = time.monotonic()
            if not self._is_tip(item):
                if now - waited_from >= self.opt.tracking_timeout:
                    self._hold(f"no tip reading for {self.opt.tracking_timeout:g} s")
                    held = True
                    waited_from = now
                continue
            if item.monotonic < since and not (since_stamp and item.header.timestamp >= since_stamp):
                self.record.event("stale", stamp=item.header.timestamp)
                continue
            reading = self._check(item, depth)
            if reading is not None:
                return reading, item, held or self.holding
            if self.in_a_row >= REJECTS_TO_HOLD and not self.holding:
                self._hold(f"{self.in_a_row} readings rejected in a row")
                held = True
                waited_from = now

    def _check(self, item: Received, depth: float, *, accept: bool = True):
        """The reading of a tip TRANSFORM in the scene, as received, or None when rejected;
        ``accept``: it becomes the gate's reference (a step's reading; a reading mid-step only
        shows that tracking is alive)."""
        m = item.message.matrix
        reg = self.opt.registration
        p_ras = reg[:3, :3] @ m[:3, 3] + reg[:3, 3]
        t_ras = reg[:3, :3] @ m[:3, 2]
        problem = self.gate.problem(m, p_ras, item.header.timestamp, max(depth - self.gate_depth, 0.0))
        if problem is not None:
            key = "jump" if problem.startswith("a jump") else problem
            self.rejected[key] = self.rejected.get(key, 0) + 1
            self.in_a_row += 1
            self.record.event("rejected", reason=problem)
            return None
        self.in_a_row = 0
        self.last_accepted = time.monotonic()
        if accept:
            self.gate.accept(p_ras, item.header.timestamp)
            self.gate_depth = depth
        return as_received(p_ras, t_ras)

    # -- what goes out after a step ------------------------------------------------------------
    def _report(self, state: str, reason: str) -> None:
        status = self.predictor.status()
        body = {"seq": self.seq, "depth": self.ctl.depth, **status, "state": state, "reason": reason,
                "rejected": sum(self.rejected.values()), "holds": self.holds}
        text = json.dumps(body)
        tip = np.eye(4)
        tip[:3, :3], tip[:3, 3] = self.ctl.Rb, self.ctl.pb
        out = [Transform(devices.PREDICTED_TIP, tip), String(devices.STATUS, text)]
        path = remaining_polydata(self.ctl)
        if path is not None:
            out.insert(0, path)
        for link in self.links:
            self._send(link, *out)
        self.record.event("status", **body)
