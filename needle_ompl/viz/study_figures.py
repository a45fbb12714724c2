"""Figures of a study (PNG and PDF), like the paper's ``fig:sphere-path-cost`` and
``fig:needle-path-spheres``.

- :func:`ratio_figure`: force ratio and length ratio against planning time (log axis): median
  line with the 10-90 % and 25-75 % quantile bands; beneath each, a Gaussian kernel density of
  the ratio at the final time;
- :func:`example_figure`: the scene whose final force ratio is the study's median, with the
  force planner's and the length planner's paths (top and side projections, coloured by f_perp).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as sps

from ..studies.analysis import pairs, ratios_at
from .figures import _figure, projections_figure, save


def ratio_figure(summary: dict[str, Any], records: Sequence[dict[str, Any]]) -> Any:
    """2 x 2: ratio medians and quantile bands over time (top), final-time densities (bottom)."""
    fig = _figure(10.0, 7.0)
    axes = fig.subplots(2, 2, height_ratios=(1.6, 1.0))
    rows = summary["over_time"]
    fr, lr = ratios_at(pairs(records), float("inf"))
    for col, (key, title, ref, final) in enumerate((
            ("force_ratio", "force ratio (length planner / force planner)", 1.0, fr),
            ("length_ratio", "length ratio (force planner / length planner)", 1.0, lr))):
        ax = axes[0, col]
        live = [r for r in rows if r[key]["count"]]
        if live:
            t = np.array([r["time"] for r in live])

            def get(name: str, key: str = key, live: list = live) -> np.ndarray:
                return np.array([r[key][name] for r in live])

            ax.fill_between(t, get("q10"), get("q90"), color="#4575b4", alpha=0.18, lw=0,
                            label="10-90 % of scenes")
            ax.fill_between(t, get("q25"), get("q75"), color="#4575b4", alpha=0.32, lw=0,
                            label="25-75 %")
            ax.plot(t, get("median"), color="#313695", lw=2, label="median")
        ax.axhline(ref, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("planning time (s)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        kde_ax = axes[1, col]
        v = np.asarray(final, float)
        if v.size > 1 and np.ptp(v) > 0:
            xs = np.linspace(v.min(), v.max(), 400)
            kde_ax.plot(xs, sps.gaussian_kde(v)(xs), color="#313695")
            kde_ax.fill_between(xs, sps.gaussian_kde(v)(xs), color="#4575b4", alpha=0.25)
        kde_ax.plot(v, np.zeros_like(v), "|", color="k", ms=8, alpha=0.5)
        kde_ax.axvline(ref, color="k", lw=0.8, ls="--")
        kde_ax.set_xlabel(f"{key.replace('_', ' ')} at {summary['time_budget']:g} s "
                          f"({summary['solved']} scenes)")
        kde_ax.set_ylabel("density")
        kde_ax.grid(alpha=0.3)
    return fig


def example_record_pair(records: Sequence[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(force run, length run) of the scene with the median final force ratio, among the scenes
    whose force plan presses at all (a straight plan has no ratio); when none does, of the
    scene with the median length ratio."""
    both = []
    for runs in pairs(records).values():
        f, g = runs.get("force"), runs.get("length")
        if f and g and f.get("solved") and g.get("solved"):
            both.append((f, g))
    if not both:
        return None
    pressing = [(g["max_force"] / f["max_force"], f, g) for f, g in both if f["max_force"] > 0]
    ranked = pressing or [(f["length"] / g["length"], f, g) for f, g in both]
    ranked.sort(key=lambda x: x[0])
    _, f, g = ranked[len(ranked) // 2]
    return f, g


def example_figure(records: Sequence[dict[str, Any]], scene) -> Any | None:
    """Projections of both planners' paths in the median scene (None if no scene is solved)."""
    from .colours import PLAN_COLOURS, Markers, plan_view

    pair = example_record_pair(records)
    if pair is None:
        return None
    f, g = ({**r, "format": "needle-ompl/plan"} for r in pair)
    views = [plan_view(f, f"force planner ({f['max_force']:.2f} mN/mm)", colour=PLAN_COLOURS[0],
                       label=f"force planner, {f['max_force']:.2f} mN/mm"),
             plan_view(g, f"length planner ({g['max_force']:.2f} mN/mm)", colour=PLAN_COLOURS[1],
                       label=f"length planner, {g['max_force']:.2f} mN/mm")]
    fig = projections_figure(views, scene, Markers.from_scene(scene))
    ratio = f"{g['max_force'] / f['max_force']:.2f}" if f["max_force"] > 0 else "none (a straight force plan)"
    fig.suptitle(f"{f['scene_name']}: force ratio {ratio}, length ratio {f['length'] / g['length']:.4f}")
    return fig


def study_figures(summary: dict[str, Any], records: Sequence[dict[str, Any]], scene_of, out_dir: Path,
                  prefix: str = "") -> list[Path]:
    """Write the ratio figure and the example figure into ``out_dir``."""
    files = save(ratio_figure(summary, records), out_dir / f"{prefix}ratios")
    pair = example_record_pair(records)
    if pair is not None:
        fig = example_figure(records, scene_of(pair[0]["scene"]))
        files += save(fig, out_dir / f"{prefix}example")
    return files
