"""The paper's analysis of a study: success, force ratio and length ratio, at the end and over time.

Per scene where both planners found a plan:

    force ratio  = max force of the length planner's plan / max force of the force planner's
    length ratio = length of the force planner's plan / length of the length planner's

A force ratio above 1 means the force planner lowered the peak shaft force; a length ratio near
1 means it did so at (almost) no cost in length. On a time grid (log-spaced up to the budget)
each planner's plan at time t is the last one in its trace found by t; a scene enters the
statistics at t once both planners have a plan. The length ratio's mean is tested against 1
with a one-sample t-test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

GRID_POINTS = 40
QUANTILES = (0.10, 0.25, 0.75, 0.90)


def pairs(records: Sequence[dict[str, Any]]) -> dict[int, dict[str, dict[str, Any]]]:
    """Records by scene and objective."""
    out: dict[int, dict[str, dict[str, Any]]] = {}
    for r in records:
        out.setdefault(int(r["scene"]), {})[r["objective"]] = r
    return out


def describe(values: Sequence[float]) -> dict[str, float | int | None]:
    """count, mean, std (sample), median, q10, q25, q75, q90, min, max."""
    v = np.asarray(values, float)
    if v.size == 0:
        return {"count": 0, "mean": None, "std": None, "median": None,
                **{f"q{round(q * 100)}": None for q in QUANTILES}, "min": None, "max": None}
    out: dict[str, float | int | None] = {
        "count": int(v.size), "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "median": float(np.median(v))}
    for q in QUANTILES:
        out[f"q{round(q * 100)}"] = float(np.quantile(v, q))
    out["min"], out["max"] = float(v.min()), float(v.max())
    return out


def best_at(trace: Sequence[dict[str, Any]], t: float) -> dict[str, Any] | None:
    """The last trace entry found by time t (traces improve monotonically)."""
    best = None
    for e in trace:
        if e["time"] <= t:
            best = e
        else:
            break
    return best


def ratios_at(by_scene: dict[int, dict[str, dict[str, Any]]], t: float) -> tuple[list[float], list[float]]:
    """(force ratios, length ratios) over scenes where both planners have a plan by t and the
    force planner's has a positive peak force (a straight plan has none: no ratio exists)."""
    fr, lr = [], []
    for runs in by_scene.values():
        if "force" not in runs or "length" not in runs:
            continue
        f = best_at(runs["force"].get("trace") or [], t)
        g = best_at(runs["length"].get("trace") or [], t)
        if f is None or g is None or not f["max_force"] > 0:
            continue
        fr.append(g["max_force"] / f["max_force"])
        lr.append(f["length"] / g["length"])
    return fr, lr


def time_grid(records: Sequence[dict[str, Any]], budget: float, points: int = GRID_POINTS) -> np.ndarray:
    """Log-spaced times from the earliest first solution (or budget/1000) to the budget."""
    firsts = [r["trace"][0]["time"] for r in records if r.get("trace")]
    lo = max(min(firsts) if firsts else budget / 1000, budget * 1e-5)
    return np.geomspace(lo, budget, points)


def summarise(records: Sequence[dict[str, Any]], envs: int, budget: float) -> dict[str, Any]:
    """The study's summary (the ``summary.json`` contract)."""
    by_scene = pairs(records)
    fr, lr = ratios_at(by_scene, math.inf)
    solved_force = sum(1 for r in by_scene.values() if r.get("force", {}).get("solved"))
    solved_length = sum(1 for r in by_scene.values() if r.get("length", {}).get("solved"))
    summary: dict[str, Any] = {
        "envs": envs,
        "finished_envs": sum(1 for r in by_scene.values() if "force" in r and "length" in r),
        "time_budget": budget,
        "solved": len(fr),
        "solved_force": solved_force,
        "solved_length": solved_length,
        "zero_force": sum(1 for r in by_scene.values()
                          if r.get("force", {}).get("trace") and r.get("length", {}).get("trace")
                          and not r["force"]["trace"][-1]["max_force"] > 0),
        "force_ratio": describe(fr),
        "length_ratio": describe(lr),
    }
    if len(lr) > 1 and np.std(lr) > 0:
        t = sps.ttest_1samp(lr, 1.0)
        summary["length_ratio"]["t_test_mean_eq_1"] = {"statistic": float(t.statistic),
                                                      "p_value": float(t.pvalue)}
    risk = [v for v in by_scene.values() if v.get("risk", {}).get("solved")]
    if risk:
        ranked = [v["risk"]["stats"]["ranking"] for v in risk if v["risk"]["stats"].get("ranking")]
        both = [(v["risk"]["max_force"], v["force"]["max_force"]) for v in risk
                if v.get("force", {}).get("solved") and v["force"]["max_force"] > 0]
        summary["risk"] = {
            "solved": len(risk),
            "ranked": len(ranked),
            # the ranking's first candidate is the force objective's own plan
            "cvar_ratio": describe([min(c["cvar"] for c in k) / k[0]["cvar"] for k in ranked]),
            "nominal_ratio": describe([r / f for r, f in both]),
        }
    grid = time_grid(records, budget)
    rows = []
    for t in grid:
        f_t, l_t = ratios_at(by_scene, float(t))
        rows.append({"time": float(t), "force_ratio": describe(f_t), "length_ratio": describe(l_t)})
    summary["over_time"] = rows
    return summary
