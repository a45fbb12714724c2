"""Simulated insertions as the viewer's plans: a scene's initial plan and executed runs.

An executed run is drawn like a plan: its record's segments (the true shaft, cut where the
tissue changes) with the plan file's needle, force model and scene, labelled
``executed run R``; the initial plan is labelled ``plan``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..path import FORMAT_VERSION, PLAN_FORMAT, read_json
from .simulations import load_simulation, plan_file, scene_of


def executed_plan(record: dict[str, Any], plan: dict[str, Any]) -> dict[str, Any]:
    """A plan-file dict of an executed run (record of :func:`.simulations.run_job`)."""
    return {"format": PLAN_FORMAT, "version": FORMAT_VERSION, "solved": True,
            "objective": f"executed run {record['run']}", "start": record["start"],
            "segments": record["segments"], "points": record["points"],
            **{k: plan[k] for k in ("needle", "force_model", "scene") if k in plan}}


def simulation_plans(folder: Path, scene_index: int, runs: Sequence[int]
                     ) -> tuple[list[tuple[dict[str, Any], str]], Any]:
    """(plan, source) pairs of scene ``scene_index``'s plan and the given runs, and the scene."""
    sim, records = load_simulation(folder)
    if not 0 <= scene_index < sim.envs:
        raise InputError("--scene-index", "", f"the simulation has scenes 0..{sim.envs - 1}, "
                         f"got {scene_index}")
    source = plan_file(folder, scene_index)
    plan = read_json(source)
    if not plan.get("segments"):
        raise InputError(str(source), "segments", "scene has no initial plan (the planner found none)")
    plan = {**plan, "objective": "plan"}
    by_run = {r["run"]: r for r in records if r["scene"] == scene_index and r.get("planned")}
    out = [(plan, str(source))]
    for run in runs:
        if run not in by_run:
            raise InputError("--run", "", f"no finished run {run} of scene {scene_index} in "
                             f"{folder / 'results.jsonl'}")
        out.append((executed_plan(by_run[run], plan), f"{folder / 'results.jsonl'}#{run}"))
    return out, scene_of(sim, scene_index)
