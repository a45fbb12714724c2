"""A live run's record in ``RUN_DIR`` (:class:`Record`).

``messages.jsonl``: one JSON line per message in or out (``dir``, ``type``, ``device``, the
header time stamp ``stamp``, the wall and monotonic times ``t``/``mono``, the content: a
TRANSFORM's 4x4, a STRING's text, a POLYDATA's point count) and per event of the loop
(``event``: command, hold, observe, rejected, stale, status, skipped), each line flushed as it is
written, so an interrupted run keeps everything up to its last line. At the end
(:meth:`Record.finish`, also after Ctrl-C) the run is written in the simulation results format
(one scene, one run: ``simulation.json``, ``plans/scene_0.json``, ``results.jsonl``,
``summary.json``), so ``needle-ompl view --simulation RUN_DIR`` shows it; its executed shaft is
what the controller knows of it: the commanded steps with the final curvature-factor estimate.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .codec import Received
from .messages import Message, PolyData, String, Transform

MESSAGES = "messages.jsonl"


def content(message: Message) -> dict[str, Any]:
    if isinstance(message, Transform):
        return {"matrix": message.matrix.tolist()}
    if isinstance(message, String):
        return {"text": message.text}
    if isinstance(message, PolyData):
        return {"points": len(message.points)}
    return {}


class Record:
    """The messages file of ``folder`` (None: nothing recorded)."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder
        self._fh: TextIO | None = None
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            self._fh = (folder / MESSAGES).open("w")

    def _write(self, obj: dict[str, Any]) -> None:
        if self._fh is not None:
            self._fh.write(json.dumps(obj, default=_plain) + "\n")
            self._fh.flush()

    def message(self, direction: str, message: Message, *, received: Received | None = None,
                sent: bool | None = None) -> None:
        t, mono = (received.received_at, received.monotonic) if received else (time.time(), time.monotonic())
        stamp = received.header.timestamp if received else None
        obj = {"dir": direction, "type": message.TYPE, "device": message.device, "t": t, "mono": mono,
               "stamp": stamp, **content(message)}
        if sent is not None:
            obj["sent"] = sent
        self._write(obj)

    def event(self, kind: str, **fields: Any) -> None:
        self._write({"event": kind, "t": time.time(), "mono": time.monotonic(), **fields})

    def finish(self, sim, problem, plan_file: str, record: dict[str, Any]) -> None:
        """Close the messages file and write the run in the simulation results format."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self.folder is None:
            return
        from ..path import write_json_atomic
        from ..studies.simulations import SIMULATION, SUMMARY, results_file, summarise
        from ..studies.simulations import plan_file as plan_path

        write_json_atomic(self.folder / SIMULATION, sim.to_dict())
        target = plan_path(self.folder, 0)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(plan_file, target)
        results = results_file(self.folder)
        results.path.unlink(missing_ok=True)
        results.append(record)
        summary = summarise(results.read(), 1)
        summary["simulation"] = sim.to_dict()
        write_json_atomic(self.folder / SUMMARY, summary)


def read_messages(folder: Path) -> list[dict[str, Any]]:
    """The lines of a record's messages file (a torn last line left out)."""
    out = []
    for line in (folder / MESSAGES).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.floating | np.integer):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON")
