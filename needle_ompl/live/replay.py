"""``steer --replay RUN_DIR``: the record's accepted readings fed to a fresh controller offline.

The controller is rebuilt from the record's ``simulation.json`` and plan (seed, noise, loop);
each ``observe`` event (the reading and whether it followed a hold) is fed in order, and every
command the controller then gives is compared with the step the record commanded (depth,
curvature, bevel angle, exactly). Tree replans are timed, so only a locally correcting loop
replays exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..simulation.controller import Controller
from ..simulation.plant import run_streams
from .record import MESSAGES, read_messages


def replay(folder: Path) -> tuple[bool, str]:
    """(same, what was found) for the record in ``folder``."""
    from ..commands.live_options import plan_and_problem
    from ..studies.simulations import load_simulation

    if not (folder / MESSAGES).is_file():
        raise InputError(str(folder), "", f"no {MESSAGES} here: not a steer record")
    sim, records = load_simulation(folder)
    if not records:
        raise InputError(str(folder / "results.jsonl"), "", "no run recorded")
    lines = read_messages(folder)
    _, _, problem, path = plan_and_problem(str(folder / "plans" / "scene_0.json"), sim.cost)
    ctl = Controller(problem, path, sim.uncertainty(), sim.loop(), run_streams(records[0]["seed"]).replanner)
    commanded = {}
    for e in lines:
        if e.get("event") == "command":
            commanded.setdefault(e["step"], (e["depth"], e["kappa"], e["phi"]))
    observed = [e for e in lines if e.get("event") == "observe"]
    n = 0
    for k in range(len(observed) + 1):
        cmd = ctl.command()
        if cmd is None or cmd.seq not in commanded:
            break
        if (cmd.depth, cmd.kappa, cmd.phi) != commanded[cmd.seq]:
            return False, (f"step {cmd.seq} differs: replayed depth {cmd.depth!r}, curvature {cmd.kappa!r}, "
                           f"bevel {cmd.phi!r}; recorded {commanded[cmd.seq]}")
        n += 1
        if k == len(observed):
            break
        r = np.asarray(observed[k]["reading"], float)
        ctl.observe((r[:3], r[3:]), fresh=bool(observed[k]["fresh"]))
    if n != len(commanded):
        return False, f"replayed {n} of {len(commanded)} recorded steps"
    return True, f"replayed {n} steps from {len(observed)} readings: every command identical to the record"
