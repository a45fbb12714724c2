"""`needle-ompl plot` and the matplotlib figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from needle_ompl import scene as scene_mod
from needle_ompl.cli import main
from needle_ompl.driver import planning
from needle_ompl.viz import colours, figures

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"


@pytest.fixture(scope="module")
def plan_files(tmp_path_factory) -> list[Path]:
    scene = scene_mod.load(DEFAULT)
    folder = tmp_path_factory.mktemp("plans")
    out = []
    for cost in ("force", "length"):
        plan = planning.plan_to_dict(planning.plan(scene, cost, "rgrrt", 0.5, seed=2))
        plan["scene"]["source"] = str(DEFAULT)
        path = folder / f"{cost}.json"
        path.write_text(json.dumps(plan))
        out.append(path)
    return out


@pytest.mark.slow
def test_plot_writes_png_and_pdf_of_every_figure(plan_files, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["plot", *map(str, plan_files), "--out", str(out), "--prefix", "plot_"]) == 0
    printed = capsys.readouterr().out.split()
    names = sorted(p.name for p in out.iterdir())
    figs = ("profile", "trace", "projections")
    assert names == sorted(f"plot_{n}.{f}" for n in figs for f in ("png", "pdf"))
    assert sorted(Path(p).name for p in printed) == names
    for name in names:
        head = (out / name).read_bytes()[:8]
        assert head.startswith(b"\x89PNG" if name.endswith(".png") else b"%PDF")


def test_figures_show_what_they_claim(plan_files):
    plans = [(json.loads(p.read_text()), str(p)) for p in plan_files]
    views = colours.plan_views(plans)
    scene = scene_mod.load(DEFAULT)
    fig = figures.profile_figure(views)
    ax_n, ax_f = fig.axes
    labels = [t.get_text() for t in ax_f.get_legend().get_texts()]
    assert any("shear threshold" in lab for lab in labels) and any("bottleneck" in lab for lab in labels)
    boundaries = sum(v.path.n_segments - 1 for v in views)
    vlines = [ln for ln in ax_n.get_lines() if ln.get_linestyle() == ":"]
    assert len(vlines) == boundaries
    trace = figures.trace_figure(views)
    steps = trace.axes[0].get_lines()
    assert len(steps) == 2 * len(views)  # a step line and improvement markers per plan
    proj = figures.projections_figure(views, scene, colours.Markers.from_scene(scene))
    top = proj.axes[0]
    assert len(top.patches) == len(scene.obstacles)
    assert len(top.collections) == len(views)


@pytest.mark.slow
def test_plot_without_trace_or_scene(plan_files, tmp_path, capsys):
    plan = json.loads(plan_files[0].read_text())
    plan["trace"] = []
    plan["scene"] = {}
    path = tmp_path / "bare.json"
    path.write_text(json.dumps(plan))
    assert main(["plot", str(path), "--out", str(tmp_path / "o"), "--format", "png"]) == 0
    assert len(list((tmp_path / "o").glob("*.png"))) == 3


def test_plot_argument_errors(plan_files, tmp_path, capsys):
    assert main(["plot", str(plan_files[0]), "--out", str(tmp_path), "--format", "gif"]) == 2
    (tmp_path / "file").write_text("x")
    assert main(["plot", str(plan_files[0]), "--out", str(tmp_path / "file")]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 2
