"""matplotlib figures of plans (Agg backend, no pyplot state): PNG and PDF.

- :func:`profile_figure`: n(s) (mN) and f_perp(s) (mN/mm) along each plan's final shape, with
  the segment boundaries (dotted, plan colour), each plan's bottleneck f_perp (over the whole
  insertion, dash-dot) and the shear threshold f_shear (red dashed);
- :func:`trace_figure`: cost versus planning time from a plan's ``trace`` (bottleneck force
  and length of every improved solution, as steps);
- :func:`projections_figure`: top (x-y) and side (x-z, y-z) projections of the paths,
  coloured by f_perp(s), among the obstacles (circles for balls, projected triangles for
  meshes; :mod:`needle_ompl.viz.shapes`), with the insertion site and target.

:func:`save` writes each figure through a temporary file and a rename. Units: mm, mN.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import Scene
from .colours import ColourScale, PlanView, colormap, colour_scale
from .shapes import Ball, Mesh, obstacle_shape

FORMATS = ("png", "pdf")


def _rgb(view: PlanView) -> tuple[float, float, float]:
    r, g, b = view.colour
    return r / 255, g / 255, b / 255


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def profile_figure(views: Sequence[PlanView]) -> Any:
    """Two stacked axes over arc length s: n(s) and f_perp(s) of every plan."""
    fig = _figure(7.5, 5.5)
    ax_n, ax_f = fig.subplots(2, 1, sharex=True)
    for v in views:
        c = _rgb(v)
        ax_n.plot(v.s, v.n, color=c, lw=1.8, label=v.label)
        ax_f.plot(v.s, v.f_perp, color=c, lw=1.8, label=f"{v.label}: final shape")
        ax_f.axhline(v.peak.cost, color=c, lw=1.0, ls="-.",
                     label=f"{v.label}: bottleneck {v.peak.cost:.3g} (tip at {v.peak.depth:.0f} mm)")
        for b in v.path.boundaries[1:-1]:
            for ax in (ax_n, ax_f):
                ax.axvline(b, color=c, lw=0.8, ls=":")
    shears = sorted({v.f_shear for v in views if v.f_shear is not None})
    for shear in shears:
        ax_f.axhline(shear, color="tab:red", lw=1.4, ls="--", label=f"shear threshold f_shear = {shear:g}")
    ax_n.set_ylabel("n(s)  (mN)")
    ax_f.set_ylabel("f\u22a5(s)  (mN/mm)")
    ax_f.set_xlabel("arc length s from the base (mm)   (dotted: segment boundaries)")
    ax_n.set_title("Internal force and shaft-to-tissue force along the path")
    ax_n.legend(loc="upper right", fontsize=8)
    ax_f.legend(loc="center", fontsize=7)
    for ax in (ax_n, ax_f):
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    return fig


def trace_figure(views: Sequence[PlanView]) -> Any:
    """Bottleneck force and length of each improved solution versus planning time."""
    fig = _figure(7.5, 5.0)
    ax_f, ax_l = fig.subplots(2, 1, sharex=True)
    for v in views:
        trace = [e for e in (v.plan.get("trace") or []) if isinstance(e, dict) and "time" in e]
        if not trace:
            continue
        t = np.array([float(e["time"]) for e in trace])
        f = np.array([np.nan if e.get("max_force") is None else float(e["max_force"]) for e in trace])
        ell = np.array([np.nan if e.get("length") is None else float(e["length"]) for e in trace])
        end = float(v.plan.get("time_budget") or t[-1])
        tt = np.append(t, max(end, t[-1]))
        c = _rgb(v)
        objective = v.plan.get("objective", "?")
        ax_f.step(tt, np.append(f, f[-1]), where="post", color=c, lw=1.8,
                  label=f"{v.label} (objective: {objective})")
        ax_f.plot(t, f, "o", color=c, ms=4)
        ax_l.step(tt, np.append(ell, ell[-1]), where="post", color=c, lw=1.8, label=v.label)
        ax_l.plot(t, ell, "o", color=c, ms=4)
    ax_f.set_ylabel("max force (mN/mm)")
    ax_l.set_ylabel("length (mm)")
    ax_l.set_xlabel("planning time (s)")
    ax_f.set_title("Best solution versus planning time (one marker per improvement)")
    for ax in (ax_f, ax_l):
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=8)
    return fig


def _obstacles_2d(ax: Any, scene: Scene | None, i: int, j: int) -> None:
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Circle

    for ob in scene.obstacles if scene is not None else ():
        shape = obstacle_shape(ob)
        if isinstance(shape, Ball):
            ax.add_patch(Circle((shape.center[i], shape.center[j]), shape.radius,
                                fc=(0.72, 0.69, 0.66, 0.45), ec=(0.4, 0.4, 0.4, 0.8), lw=0.8))
        elif isinstance(shape, Mesh):
            tris = shape.vertices[:, [i, j]][shape.faces]
            ax.add_collection(PolyCollection(tris, fc=(0.72, 0.69, 0.66, 0.08), ec="none"))


def projections_figure(views: Sequence[PlanView], scene: Scene | None = None,
                       markers: Any = None, scale: ColourScale | None = None) -> Any:
    """Top (x-y) and side (x-z, y-z) views of the paths coloured by f_perp, with obstacles."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import ListedColormap, Normalize

    scale = scale or colour_scale("f_perp", views)
    cmap = ListedColormap(colormap(scale.cmap)(np.linspace(0, 1, 256)))
    norm = Normalize(scale.vmin, scale.vmax)
    fig = _figure(12.0, 5.2)
    axes = fig.subplots(1, 3)
    names = "xyz"
    for ax, (i, j), title in zip(axes, ((0, 1), (0, 2), (1, 2)),
                                 ("top view (x-y)", "side view (x-z)", "side view (y-z)"), strict=True):
        _obstacles_2d(ax, scene, i, j)
        for v in views:
            p = v.points[:, [i, j]]
            segs = np.stack([p[:-1], p[1:]], axis=1)
            lc = LineCollection(segs, cmap=cmap, norm=norm, lw=3.2)
            lc.set_array(0.5 * (v.f_perp[:-1] + v.f_perp[1:]))
            ax.add_collection(lc)
            ax.plot(p[:, 0], p[:, 1], color=_rgb(v), lw=0.8, alpha=0.9, label=v.label)
        if markers is not None:
            ax.plot(markers.insertion[i], markers.insertion[j], "o", color="#7b3294", ms=7, label="insertion")
            ax.plot(markers.target[i], markers.target[j], "*", color="#1a9850", ms=12, label="target")
            d = markers.target_direction
            if d is not None:
                ax.annotate("", xy=(markers.target[i] + 8 * d[i], markers.target[j] + 8 * d[j]),
                            xytext=(markers.target[i], markers.target[j]),
                            arrowprops={"arrowstyle": "->", "color": "#1a9850"})
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel(f"{names[i]} (mm)")
        ax.set_ylabel(f"{names[j]} (mm)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=list(axes), shrink=0.8,
                 label="f\u22a5(s) of the final shape (mN/mm)")
    return fig


def save(fig: Any, out_base: str | Path, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``out_base.<fmt>`` for each format, atomically; returns the files."""
    out_base = Path(out_base)
    written = []
    for fmt in formats:
        target = out_base.with_name(f"{out_base.name}.{fmt}")
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".{fmt}", dir=target.parent)
        os.close(fd)
        try:
            fig.savefig(tmp, format=fmt, dpi=150)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        written.append(target)
    return written


def all_figures(views: Sequence[PlanView], out_dir: str | Path, scene: Scene | None = None,
                markers: Any = None, prefix: str = "", formats: Sequence[str] = FORMATS) -> list[Path]:
    """Profile, trace and projections figures of ``views`` into ``out_dir``."""
    out_dir = Path(out_dir)
    files: list[Path] = []
    for name, fig in (("profile", profile_figure(views)), ("trace", trace_figure(views)),
                      ("projections", projections_figure(views, scene, markers))):
        files += save(fig, out_dir / f"{prefix}{name}", formats)
    return files
