"""One simulated insertion, open or closed loop (:func:`simulate`): the controller
(:mod:`.controller`) driving the simulated needle and sensor (:mod:`.plant`).

After each commanded step the needle executes it and the sensor reads the tip; the controller
observes the reading as received (float32, :func:`.sensing.as_received`). The true tip only
measures the outcome (:mod:`.outcome`). The run's generators (:func:`.plant.run_streams`) make it
reproducible and give the open and closed loop of one seed the same needle and sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..path import NeedlePath
from ..problem import NeedleProblem
from .controller import Controller, Loop, Replan
from .needle import Uncertainty
from .plant import SimulatedNeedle, run_streams
from .sensing import as_received


@dataclass
class Execution:
    """What one run did: the executed shaft (true segments, base -> tip), the needle's draws."""

    path: NeedlePath
    factor: float
    true_kappa_max: float
    replans: list[Replan] = field(default_factory=list)
    factor_estimate: float = 1.0
    """The controller's final estimate of ``factor`` (1 in open loop)."""
    stopped: str | None = None
    """Why the controller stopped early (a step it found unsafe), or None."""


def simulate(problem: NeedleProblem, plan: NeedlePath, u: Uncertainty, loop: Loop, seed: int) -> Execution:
    """Execute ``plan`` on the problem's scene under ``u`` (see the module docstring)."""
    streams = run_streams(seed)
    needle = SimulatedNeedle(problem.scene, plan.start_position, plan.start_rotation, u, streams.needle,
                             streams.sensor)
    controller = Controller(problem, plan, u, loop, streams.replanner)
    drive(controller, needle)
    return Execution(needle.path(), needle.factor, needle.kappa_max, controller.replans, controller.factor,
                     controller.stopped)


def drive(controller: Controller, needle: SimulatedNeedle) -> None:
    """Run ``controller`` on the simulated ``needle`` to the end of the insertion: each command
    executed, the tip read and observed as received (module docstring)."""
    while (cmd := controller.command()) is not None:
        needle.execute(cmd)
        controller.observe(as_received(*needle.read()))
