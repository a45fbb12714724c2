"""The JSON the STRING messages carry (:mod:`.devices`): commands, the robot's state, the status.

``NeedleCommand`` (project -> robot): ``{"seq": n, "depth": mm, "bevel": rad, "curvature": 1/mm,
"hold": bool}``: reach absolute insertion depth ``depth`` with the bevel at absolute angle
``bevel`` (about the needle's axis, from the insertion pose's x axis carried along the shaft)
along an arc of ``curvature``; ``hold``: stop where you are and stay (depth is then the last
one confirmed). ``seq`` rises with every command; a robot executes a command only if its seq is
above the last it executed, so a stale or repeated command never moves the needle.

``NeedleState`` (robot -> project): ``{"seq": n, "depth": mm, "state": "reached" | "moving" |
"holding"}``: the last command it took and where it is; sent when a command is reached, when
it holds, and when a connection opens (so a controller that reconnects knows what was done).

``NeedleStatus`` (project -> navigation): ``{"seq", "depth", "target_error" (mm, the estimate's
predicted miss), "peak_force" (mN/mm, the predicted bottleneck of the whole insertion),
"p_damage" (the shear model's probability at that peak, null without one), "state": running |
hold | done | aborted, "reason", "rejected" (readings rejected so far), "holds"}``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any

from .header import WireError

COMMAND_KEYS = ("seq", "depth", "bevel", "curvature", "hold")
STATES = ("reached", "moving", "holding")


@dataclass(frozen=True)
class NeedleCommand:
    seq: int
    depth: float
    bevel: float
    curvature: float
    hold: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> NeedleCommand:
        obj = _object(text, "NeedleCommand")
        missing = [k for k in COMMAND_KEYS if k not in obj]
        if missing:
            raise WireError("value", f"NeedleCommand without {', '.join(missing)}")
        cmd = cls(int(obj["seq"]), _number(obj, "depth"), _number(obj, "bevel"), _number(obj, "curvature"),
                  bool(obj["hold"]))
        if cmd.depth < 0.0 or cmd.curvature < 0.0:
            raise WireError("value", "NeedleCommand with a negative depth or curvature")
        return cmd


@dataclass(frozen=True)
class NeedleState:
    seq: int
    depth: float
    state: str

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> NeedleState:
        obj = _object(text, "NeedleState")
        if obj.get("state") not in STATES or "seq" not in obj:
            raise WireError("value", f"NeedleState needs seq and a state of {', '.join(STATES)}")
        return cls(int(obj["seq"]), _number(obj, "depth"), str(obj["state"]))


def _object(text: str, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise WireError("value", f"{what} is not JSON ({e.msg})") from e
    if not isinstance(obj, dict):
        raise WireError("value", f"{what} is not a JSON object")
    return obj


def _number(obj: dict[str, Any], key: str) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WireError("value", f"{key} is not a finite number")
    return float(v)
