"""Benchmark: time from ``needle-ompl view`` start to a rendered scene, and static HTML size.

    .venv/bin/python scripts/bench_viewer.py [--runs 5] [--time 3] [--shots docs]

1. Plans the default scene (``scenes/default.yaml``) with the force and the length objective
   (``needle-ompl plan ... --time T --out``).
2. Time to first render: a headless Chromium (Debian's, via Playwright) is started once, as a
   user's browser already is; then per run, the clock starts with the subprocess
   ``needle-ompl view PLANS --no-browser`` and stops when the browser shows the complete
   scene (sentinel present and two frames drawn after ``page.goto`` of the printed URL).
   Median, min and max over ``--runs`` runs, for one plan and for both plans; the time to the
   printed URL is reported too.
3. Static HTML size: the default scene grown to 50 spheres (the extra ones kept clear of both
   plans), both plans, ``needle-ompl view ... --scene S --html OUT``.

Targets: first render < 3 s, HTML < 5 MB. With ``--shots DIR`` it also writes
``DIR/view_default.png`` (both plans, coloured by f_perp) and ``DIR/view_animation.png``
(the insertion animation, tip at 3/4 depth) of the default scene.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from needle_ompl import scene as scene_mod
from needle_ompl.path import read_json
from needle_ompl.viz import browser
from needle_ompl.world.obstacles import Sphere

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"
CLI = [sys.executable, "-m", "needle_ompl.cli"]


def plan(cost: str, seconds: float, out: Path) -> Path:
    subprocess.run([*CLI, "plan", str(DEFAULT), "--cost", cost, "--time", str(seconds), "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    return out


def stop(proc: subprocess.Popen) -> None:
    """Ctrl-C the view command's process group and reap it."""
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=30)
    proc.stdout.close()
    proc.stderr.close()


def time_to_render(chromium, plans: list[Path], runs: int) -> tuple[list[float], list[float]]:
    """Per run: (seconds to the printed URL, seconds to the rendered scene), both from start."""
    to_url, to_render = [], []
    for _ in range(runs):
        context = chromium.new_context(viewport=browser.VIEWPORT)
        page = context.new_page()
        t0 = time.perf_counter()
        proc, url = browser.start_view(plans, timeout=120)
        t_url = time.perf_counter()
        try:
            page.goto(url)
            browser.wait_for_scene(page, timeout=120)
            t_done = time.perf_counter()
        finally:
            stop(proc)
            context.close()
        to_url.append(t_url - t0)
        to_render.append(t_done - t0)
    return to_url, to_render


def fifty_sphere_scene(plans: list[Path], out: Path, seed: int = 0) -> Path:
    """The default scene plus random spheres, kept clear of both plans, up to 50 in all."""
    base = scene_mod.load(DEFAULT)
    points = np.vstack([np.asarray(read_json(p)["points"], float) for p in plans])
    rng = np.random.default_rng(seed)
    spheres = list(base.obstacles)
    keep_out = base.needle.tube_radius + 1.0
    while len(spheres) < 50:
        radius = float(rng.uniform(2.0, 6.0))
        centre = rng.uniform(base.bounds_low + radius, base.bounds_high - radius)
        if np.min(np.linalg.norm(points - centre, axis=1)) > radius + keep_out:
            spheres.append(Sphere(centre, radius))
    scene = scene_mod.Scene(base.needle, base.insertion, base.target, base.target_direction,
                            tuple(spheres), base.force_model, base.bounds_low, base.bounds_high,
                            name="default-50-spheres")
    scene_mod.save(out, scene)
    return out


def html_size(plans: list[Path], scene: Path, out: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    subprocess.run([*CLI, "view", *map(str, plans), "--scene", str(scene), "--html", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    return out.stat().st_size, time.perf_counter() - t0


def screenshots(chromium, plans: list[Path], folder: Path) -> list[Path]:
    """view_default.png and view_animation.png of the default scene (static page)."""
    folder = folder.resolve()
    html = folder / ".view_default.html"
    subprocess.run([*CLI, "view", *map(str, plans), "--scene", str(DEFAULT), "--html", str(html)],
                   check=True, stdout=subprocess.DEVNULL)
    context = chromium.new_context(viewport=browser.VIEWPORT)
    try:
        page = context.new_page()
        page.goto(html.as_uri())
        browser.wait_for_scene(page)
        browser.screenshot(page, folder / "view_default.png")
        browser.seek_animation(page, 3.0)  # of about 4 s: the tip at three quarters depth
        browser.screenshot(page, folder / "view_animation.png")
    finally:
        context.close()
        html.unlink()
    return [folder / "view_default.png", folder / "view_animation.png"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs per case (default 5)")
    ap.add_argument("--time", type=float, default=3.0, help="planning budget per plan, s (default 3)")
    ap.add_argument("--shots", type=Path, metavar="DIR", help="also write the docs screenshots here")
    args = ap.parse_args()
    if browser.chromium_path() is None:
        sys.exit("no chromium found (apt-get install chromium, or set NEEDLE_OMPL_CHROMIUM)")
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        plans = [plan(cost, args.time, tmpdir / f"{cost}.json") for cost in ("force", "length")]
        big = fifty_sphere_scene(plans, tmpdir / "fifty.yaml")
        size, write_s = html_size(plans, big, tmpdir / "fifty.html")
        with sync_playwright() as pw:
            t0 = time.perf_counter()
            chromium = browser.launch(pw)
            launch_s = time.perf_counter() - t0
            try:
                rows = [(label, *time_to_render(chromium, ps, args.runs))
                        for label, ps in (("1 plan (force)", plans[:1]), ("2 plans (force, length)", plans))]
                shots = screenshots(chromium, plans, args.shots) if args.shots else []
            finally:
                chromium.close()

    print(f"viewer benchmark, default scene, {args.runs} runs each (Chromium launch, once: {launch_s:.2f} s)")
    print(f"{'case':<44} {'median':>8} {'min':>7} {'max':>7}  target")
    for label, to_url, to_render in rows:
        print(f"{'view ' + label + ': URL printed':<44} {statistics.median(to_url):7.2f}s "
              f"{min(to_url):6.2f}s {max(to_url):6.2f}s")
        print(f"{'view ' + label + ': scene rendered':<44} {statistics.median(to_render):7.2f}s "
              f"{min(to_render):6.2f}s {max(to_render):6.2f}s  < 3 s")
    print(f"{'static HTML, 50 spheres + 2 plans: size':<44} {size / 1e6:7.2f} MB{'':<16}< 5 MB"
          f"  (written in {write_s:.2f} s)")
    for shot in shots:
        print(f"wrote {shot}")


if __name__ == "__main__":
    main()
