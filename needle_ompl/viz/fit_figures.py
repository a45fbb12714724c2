"""Figures of a model fit (matplotlib, Agg backend), after the paper's fitting figures.

- :func:`model_forces`: measured vs predicted insertion force along one run, the error, and
  the rotation velocity, with the predicted and labelled shearing depths (``fig:model-forces``).
- :func:`correlation`: predicted vs labelled shearing depth, fitting runs vs held-out runs
  (``fig:correlation``); never-shears predictions sit on the top edge as open markers.
- :func:`multifit_tau`: tau_D over all runs vs fitting-set size, median and quartiles of the
  repeated fits (``fig:multifit-tau``).

Every figure is written through a temporary file and a rename. Titles say "synthetic" when the
runs are bench-generated.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..fitting.rundata import Run  # noqa: E402

COLORS = {"force-single": "tab:blue", "force-double": "tab:orange", "shear-single": "tab:green",
          "shear-double": "tab:red"}


def _save(fig, out: str | Path) -> Path:
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp")
    fig.savefig(tmp, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(out)
    return out


def _tag(synthetic: bool) -> str:
    return " (synthetic data)" if synthetic else ""


def model_forces(run: Run, predictions: Sequence[tuple[str, np.ndarray, float]], out: str | Path) -> Path:
    """``predictions``: (label, predicted force per sample (mN), predicted shear depth or inf)."""
    fig, (ax_f, ax_e, ax_w) = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True,
                                           gridspec_kw={"height_ratios": [3, 1.5, 1]})
    d = run.depth
    ax_f.plot(d, run.insertion_force, ".", ms=3, color="0.35", label="measured")
    for i, (label, pred, depth) in enumerate(predictions):
        color = COLORS.get(label, f"C{i}")
        ax_f.plot(d, pred, "-", lw=1.4, color=color, label=label)
        ax_e.plot(d, pred - run.insertion_force, "-", lw=1, color=color)
        if math.isfinite(depth):
            for ax in (ax_f, ax_e, ax_w):
                ax.axvline(depth, color=color, ls="--", lw=1)
        else:
            ax_f.plot([], [], " ", label=f"{label}: predicted never to shear")
    if run.shear_depth is not None:
        for ax in (ax_f, ax_e, ax_w):
            ax.axvline(run.shear_depth, color="k", ls=":", lw=1.2)
        ax_f.plot([], [], "k:", label="labelled shearing")
    ax_f.plot([], [], "k--", lw=1, label="predicted shearing")
    ax_f.set_ylabel("insertion force (mN)")
    ax_f.legend(fontsize=8, loc="upper left")
    ax_f.set_title(f"{run.name}: measured vs modelled insertion force{_tag(run.synthetic)}", fontsize=10)
    ax_e.axhline(0, color="0.6", lw=0.8)
    ax_e.set_ylabel("error (mN)")
    if run.rotation_time is not None and run.rotation_velocity is not None:
        t = np.append(run.rotation_time, run.time[-1] if run.n_samples else run.rotation_time[-1])
        ax_w.step(t * run.insertion_speed, np.append(run.rotation_velocity, run.rotation_velocity[-1]),
                  where="post", color="0.3")
    else:
        ends = np.cumsum(run.length)
        ax_w.step(np.concatenate([[0], ends]), [1 - s.duty_fraction for s in run.segments] +
                  [1 - run.segments[-1].duty_fraction], where="post", color="0.3")
    ax_w.set_ylabel("rotation\n(rev/s)" if run.rotation_time is not None else "time\nrotating")
    ax_w.set_xlabel("insertion depth (mm)")
    hi = run.shear_depth if run.shear_depth is not None else (d[-1] if d.size else run.total_length)
    hi = min(max([hi] + [p[2] for p in predictions if math.isfinite(p[2])]), run.total_length)
    ax_w.set_xlim(0, hi * 1.02)
    return _save(fig, out)


def correlation(entries: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray, float]],
                out: str | Path, synthetic: bool = False) -> Path:
    """``entries``: (label, labelled depths, predicted depths (inf: never), train mask, tau_D)."""
    n = len(entries)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, (label, true, pred, train, tau) in zip(axes.flat, entries, strict=False):
        true, pred, train = np.asarray(true, float), np.asarray(pred, float), np.asarray(train, bool)
        finite = np.isfinite(pred)
        top = float(max(np.nanmax(true), np.max(pred[finite], initial=0.0))) * 1.08
        ax.plot([0, top], [0, top], ":", color="0.5")
        for mask, color, name in ((train, "yellowgreen", "fitting runs"), (~train, "tab:blue", "held out")):
            ax.plot(true[mask & finite], pred[mask & finite], "o", ms=4, color=color, label=name)
            ax.plot(true[mask & ~finite], np.full(int(np.sum(mask & ~finite)), top), "^", ms=6,
                    mfc="none", color=color)
        ax.set_xlim(0, top * 1.02)
        ax.set_ylim(0, top * 1.02)
        ax.set_title(f"{label}: tau_D = {tau:.3f}", fontsize=10)
        ax.set_xlabel("labelled shearing depth (mm)")
        ax.set_ylabel("predicted shearing depth (mm)")
        ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Predicted vs labelled shearing depth" + _tag(synthetic) +
                 "\n(open triangles at the top: predicted never to shear)", fontsize=10)
    fig.tight_layout()
    return _save(fig, out)


def multifit_tau(sizes: Sequence[int], quartiles: dict[str, np.ndarray], out: str | Path,
                 repeats: int = 10, synthetic: bool = False) -> Path:
    """``quartiles[label]``: (len(sizes), 3) lower quartile, median, upper quartile of tau_D."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    x = np.asarray(sizes)
    for i, (label, q) in enumerate(quartiles.items()):
        color = COLORS.get(label, f"C{i}")
        ax.fill_between(x, q[:, 0], q[:, 2], color=color, alpha=0.18, lw=0)
        ax.plot(x, q[:, 1], "-", color=color, lw=1.6, label=label)
    ax.set_xlabel("fitting-set size (runs)")
    ax.set_ylabel("tau_D over all runs")
    ax.set_title(f"tau_D vs fitting-set size: median and quartiles of {repeats} fits{_tag(synthetic)}",
                 fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return _save(fig, out)
