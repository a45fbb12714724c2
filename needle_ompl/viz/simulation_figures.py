"""Figures of simulated insertions (PNG and PDF):

- :func:`paths_figure`: the executed insertions of one scene over its plan (top and side views,
  among the obstacles, with the target) and their distance from the plan against depth;
- :func:`distribution_figure`: empirical distributions (CDFs) of target error and executed peak
  f_perp, one curve per group of runs (closed vs open loop, force vs length objective).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .figures import _figure, _obstacles_2d, save

FRAME = 15.0
"""mm around the paths the views show."""
_GROUP_COLOURS = ("#1b7837", "#762a83", "#e08214", "#2166ac", "#b2182b", "#4d4d4d")


def paths_figure(scene: Any, plan_points: np.ndarray | None, groups: Mapping[str, Sequence[dict[str, Any]]],
                 out_base: Path) -> list[Path]:
    """Executed paths (``points`` of each run record, one colour per group) over the plan, framed
    on the paths + ``FRAME`` mm, and each run's distance from the plan against insertion depth
    (executed and planned points at equal arc length); returns the files."""
    fig = _figure(13.0, 4.4)
    axes = fig.subplots(1, 4, width_ratios=(1, 1, 1, 1.25))
    names = "xyz"
    everything = [np.asarray(r["points"]) for runs in groups.values() for r in runs]
    if plan_points is not None and len(plan_points):
        everything.append(plan_points)
    lo, hi = (np.vstack(everything).min(axis=0) - FRAME, np.vstack(everything).max(axis=0) + FRAME)
    for ax, (i, j), title in zip(axes[:3], ((0, 1), (0, 2), (1, 2)),
                                 ("top view (x-y)", "side view (x-z)", "side view (y-z)"), strict=True):
        _obstacles_2d(ax, scene, i, j)
        for colour, (label, runs) in zip(_GROUP_COLOURS, groups.items(), strict=False):
            for k, rec in enumerate(runs):
                p = np.asarray(rec["points"])
                ax.plot(p[:, i], p[:, j], color=colour, lw=0.7, alpha=0.5, label=label if k == 0 else None)
        if plan_points is not None and len(plan_points):
            ax.plot(plan_points[:, i], plan_points[:, j], color="black", lw=1.4, ls="--", label="plan")
        ax.plot(scene.target[i], scene.target[j], "*", color="#1a9850", ms=12, label="target")
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{names[i]} (mm)")
        ax.set_ylabel(f"{names[j]} (mm)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    ax = axes[3]
    if plan_points is not None and len(plan_points) > 1:
        for colour, (label, runs) in zip(_GROUP_COLOURS, groups.items(), strict=False):
            for k, rec in enumerate(runs):
                p = np.asarray(rec["points"])
                depth = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
                ax.plot(depth, distance_to_polyline(p, plan_points), color=colour, lw=0.7, alpha=0.5,
                        label=label if k == 0 else None)
        ax.set_yscale("symlog", linthresh=0.1)
    ax.legend(fontsize=7, loc="best")
    ax.set_xlabel("insertion depth (mm)")
    ax.set_ylabel("distance from the plan (mm)")
    ax.set_title("deviation from the plan")
    ax.grid(alpha=0.3)
    return save(fig, out_base)


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (m,) from each point to the polyline through ``line`` (k, 3)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.einsum("mkj,kj->mk", points[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-300)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)


def _ecdf(ax: Any, values: np.ndarray, label: str, colour: str) -> None:
    v = np.sort(values)
    ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", color=colour, lw=1.6, label=label)


def distribution_figure(groups: Mapping[str, Sequence[dict[str, Any]]], out_base: Path,
                        title: str = "") -> list[Path]:
    """CDFs of target error (mm, log axis) and executed peak f_perp (mN/mm), per group."""
    fig = _figure(11.0, 4.2)
    ax_e, ax_f = fig.subplots(1, 2)
    for colour, (label, recs) in zip(_GROUP_COLOURS, groups.items(), strict=False):
        done = [r for r in recs if r.get("planned")]
        if not done:
            continue
        _ecdf(ax_e, np.maximum([r["target_error"] for r in done], 1e-4), label, colour)
        _ecdf(ax_f, np.array([r["peak_force"] for r in done]), label, colour)
    ax_e.set_xscale("log")
    ax_e.axvline(0.5, color="grey", ls=":", lw=1)
    ax_e.set_xlabel("target error (mm)")
    ax_f.set_xlabel("executed peak f\u22a5 over the insertion (mN/mm)")
    for ax in (ax_e, ax_f):
        ax.set_ylabel("fraction of runs")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title)
    return save(fig, out_base)
