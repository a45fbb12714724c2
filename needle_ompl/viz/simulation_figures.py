"""Figures of simulated insertions (PNG and PDF):

- :func:`paths_figure`: the executed insertions of one scene over its plan (top and side views,
  among the obstacles), with the target;
- :func:`distribution_figure`: empirical distributions (CDFs) of target error and executed peak
  f_perp, one curve per group of runs (closed vs open loop, force vs length objective).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .figures import _figure, _obstacles_2d, save

_GROUP_COLOURS = ("#1b7837", "#762a83", "#e08214", "#2166ac", "#b2182b", "#4d4d4d")


def paths_figure(scene: Any, plan_points: np.ndarray | None, runs: Sequence[dict[str, Any]],
                 out_base: Path) -> list[Path]:
    """Executed paths (``points`` of each run record) over the plan; returns the files."""
    fig = _figure(12.0, 4.8)
    axes = fig.subplots(1, 3)
    names = "xyz"
    for ax, (i, j), title in zip(axes, ((0, 1), (0, 2), (1, 2)),
                                 ("top view (x-y)", "side view (x-z)", "side view (y-z)"), strict=True):
        _obstacles_2d(ax, scene, i, j)
        for k, rec in enumerate(runs):
            p = np.asarray(rec["points"])
            ax.plot(p[:, i], p[:, j], color="#2166ac", lw=0.7, alpha=0.55,
                    label="executed" if k == 0 else None)
        if plan_points is not None and len(plan_points):
            ax.plot(plan_points[:, i], plan_points[:, j], color="black", lw=1.4, ls="--", label="plan")
        ax.plot(scene.target[i], scene.target[j], "*", color="#1a9850", ms=12, label="target")
        ax.plot(scene.insertion[i], scene.insertion[j], "o", color="#7b3294", ms=6, label="insertion")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel(f"{names[i]} (mm)")
        ax.set_ylabel(f"{names[j]} (mm)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    return save(fig, out_base)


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
