"""The noise and the controller an execution runs unless told otherwise: one set for ``simulate``,
``risk``, ``plan --risk-runs`` and the risk objective's ranking (``--cost risk``).

They are the risk study's protocol (``scripts/bench_risk.py``, docs/simulation.md): a needle
whose curvature factor has a relative sd of 0.15 per run (the gel bench's own spread of
kappa_max) with relative noise 0.1 per mm of insertion, a bevel landing within 0.05 rad of the
commanded angle and a tip sensed with 0.3 mm per axis; closed loop, the rest of the plan
corrected locally (:mod:`.correction`) every 10 mm, a tree replan given at most 0.1 s. A run
with no noise is asked for (``--kappa-sd 0 --kappa-noise 0 --phi-sd 0 --sensor-sd 0``), never
implied. Plain numbers only: the command parsers read them without loading the simulator.
"""

from __future__ import annotations

NOISE: dict[str, float] = {"kappa_sd": 0.15, "kappa_noise": 0.1, "phi_sd": 0.05, "sensor_sd": 0.3}
"""Relative curvature sd per run, relative curvature noise per mm, bevel-angle sd (rad),
tip-sensor position sd per axis (mm): :class:`.needle.Uncertainty`'s fields."""
LOOP = "closed"
"""closed: the controller corrects from the sensed tip; open: the plan runs unchanged."""
CORRECTION = "local"
"""local: correct the rest of the plan locally first; tree: replan through the tree every time."""
REPLAN_EVERY: dict[str, float] = {"local": 10.0, "tree": 2.0}
"""mm of insertion between replans, by correction (``--replan-every`` unless given); the local
value is :data:`.controller.LOCAL_REPLAN_EVERY`."""
REPLAN_TIME = 0.1
"""s: the longest tree replan; past it the previous plan is kept."""
