"""The viewer in a real headless Chromium (Debian's ``chromium``, driven by Playwright).

Both the live viewer (``needle-ompl view --no-browser``, a subprocess) and the static page
(``needle-ompl view --html``, opened from ``file://``) are loaded; the tests wait for the
scene's sentinel, check the objects in the viewer's scene tree, and check in the screenshot
that the needle is there and coloured (the pixels that change when the tubes are hidden are
saturated and span several hues of the colormap), that the f_perp / n button recolours it and
that the insertion animation shows a partial needle; a skin-entry scene's page shows its skin
and a disc where each alternative enters.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import clirun
import numpy as np
import pytest

from needle_ompl import scene as scene_mod
from needle_ompl.driver import planning
from needle_ompl.viz import browser

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"
N_OBSTACLES = len(scene_mod.load(DEFAULT).obstacles)
KEYS = ("p0_force", "p1_length")
SWITCH = "colour by f_perp / n"

if browser.chromium_path() is None:
    pytest.skip("no chromium installed (apt-get install chromium)", allow_module_level=True)


@pytest.fixture(scope="module")
def plan_files(tmp_path_factory) -> list[Path]:
    """The force planner's and the length planner's plans for the default scene."""
    scene = scene_mod.load(DEFAULT)
    folder = tmp_path_factory.mktemp("plans")
    out = []
    for cost in ("force", "length"):
        plan = planning.plan_to_dict(planning.plan(scene, cost, "rgrrt", 0.6, seed=4))
        assert plan["solved"]
        plan["scene"]["source"] = str(DEFAULT)
        path = folder / f"{cost}.json"
        path.write_text(json.dumps(plan))
        out.append(path)
    return out


@pytest.fixture(scope="module")
def chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = browser.launch(pw)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(chromium):
    context = chromium.new_context(viewport=browser.VIEWPORT)
    pg = context.new_page()
    pg.set_default_timeout(90_000)
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.errors = errors
    try:
        yield pg
    finally:
        context.close()


@pytest.fixture(scope="module")
def live_url(plan_files):
    """A running ``needle-ompl view FORCE LENGTH --no-browser``; stopped like Ctrl-C after."""
    proc, url = browser.start_view(plan_files, timeout=120)
    try:
        yield url
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


@pytest.fixture(scope="module")
def static_html(plan_files, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("html") / "view.html"
    done = clirun.run("view", *plan_files, "--html", out)
    assert done.returncode == 0, done.stderr
    return out


def check_scene_tree(pg) -> dict[str, dict]:
    tree = browser.scene_objects(pg)
    obj = "/<object>"
    obstacles = [p for p in tree if p.startswith("/meshcat/obstacles/") and p.endswith(obj)]
    assert len(obstacles) == N_OBSTACLES
    assert all(tree[p]["type"] == "Mesh" and tree[p]["transparent"] for p in obstacles)
    for marker in ("insertion", "target", "target_direction/shaft", "target_direction/head"):
        assert tree[f"/meshcat/markers/{marker}{obj}"]["type"] == "Mesh"
    assert tree["/meshcat/bounds" + obj]["type"] == "LineSegments"
    for key in KEYS:
        for q, shown in (("f_perp", True), ("n", False)):
            node = tree[f"/meshcat/plans/{key}/{q}"]
            tube = tree[f"/meshcat/plans/{key}/{q}{obj}"]
            assert tube["type"] == "Mesh" and tube["vertexColors"] and node["visible"] is shown
        assert tree[f"/meshcat/plans/{key}/collar{obj}"]["type"] == "Mesh"
        frames = [p for p in tree if p.startswith(f"/meshcat/insertion/{key}/") and p.endswith(obj)]
        assert len(frames) == 40
    hud = "/Cameras/default/rotated/<object>/hud/"
    for panel, shown in (("colourbar_f_perp", True), ("colourbar_n", False), ("legend", True)):
        assert tree[hud + panel + obj]["textured"] and tree[hud + panel]["visible"] is shown
    assert pg.evaluate("() => viewer.animator.actions.length") > 40
    assert pg.evaluate(f"() => {json.dumps(SWITCH)} in viewer.gui_controllers")
    return tree


def set_tubes_visible(pg, visible: bool) -> None:
    pg.evaluate("""([keys, v]) => { for (const k of keys)
        for (const q of ['f_perp', 'n'])
          viewer.scene_tree.find(['meshcat', 'plans', k, q]).object.children[0].visible = v; }""",
                [list(KEYS), visible])
    browser.redraw(pg)


def needle_pixels(pg, shot: np.ndarray) -> np.ndarray:
    """The (N, 3) pixels of ``shot`` that change when the plan tubes are hidden."""
    set_tubes_visible(pg, False)
    bare = browser.screenshot(pg)
    set_tubes_visible(pg, True)
    return shot[np.abs(shot.astype(int) - bare.astype(int)).max(axis=2) > 40]


def check_picture(shot: np.ndarray, needle: np.ndarray) -> None:
    """Not blank or black; the needle covers a visible area, saturated, in several hues."""
    grey = shot.mean(axis=2)
    assert grey.mean() > 80 and grey.std() > 8, "blank or black canvas"
    assert (grey < 10).mean() < 0.2
    assert len(needle) > 1500, f"only {len(needle)} needle pixels"
    px = needle.astype(float)
    saturation = px.max(axis=1) - px.min(axis=1)
    assert (saturation > 40).mean() > 0.6, "needle not coloured"
    hues = hue_histogram(needle[saturation > 40])
    assert (hues > 0.03).sum() >= 3, f"needle in too few hues: {np.round(hues, 2)}"


def hue_histogram(px: np.ndarray, bins: int = 12) -> np.ndarray:
    """Fraction of pixels per hue bin."""
    from matplotlib.colors import rgb_to_hsv

    h = rgb_to_hsv(px.reshape(-1, 1, 3) / 255.0)[:, 0, 0]
    counts, _ = np.histogram(h, bins=bins, range=(0, 1))
    return counts / max(len(h), 1)


def changed_pixels(a: np.ndarray, b: np.ndarray) -> int:
    return int((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 40).sum())


def check_viewer(pg, out: Path) -> None:
    browser.wait_for_scene(pg, timeout=90)
    check_scene_tree(pg)
    shot = browser.screenshot(pg, out / "scene.png")
    needle = needle_pixels(pg, shot)
    check_picture(shot, needle)

    browser.press_control(pg, SWITCH)  # recolour by n(s)
    tree = browser.scene_objects(pg)
    for key in KEYS:
        plan = f"/meshcat/plans/{key}"
        assert tree[plan + "/n"]["visible"] and not tree[plan + "/f_perp"]["visible"]
    assert tree["/Cameras/default/rotated/<object>/hud/colourbar_n"]["visible"]
    by_n = browser.screenshot(pg, out / "scene_n.png")
    assert changed_pixels(by_n, shot) > 500
    browser.press_control(pg, SWITCH)

    duration = browser.seek_animation(pg, 2.0)  # halfway through the insertion
    assert duration > 2.0
    tree = browser.scene_objects(pg)
    assert not tree["/meshcat/plans"]["visible"]
    shown = [p for p in tree if p.startswith(f"/meshcat/insertion/{KEYS[0]}/") and p.count("/") == 4
             and tree[p]["visible"]]
    assert len(shown) == 1 and 10 < int(shown[0].rsplit("/", 1)[1]) < 30, shown
    mid = browser.screenshot(pg, out / "animation.png")
    assert changed_pixels(mid, shot) > 300
    assert pg.errors == []


@pytest.mark.slow
def test_live_viewer_shows_the_coloured_needle(page, live_url, tmp_path):
    assert live_url.startswith("http://127.0.0.1:")
    page.goto(live_url)
    check_viewer(page, tmp_path)
    # the page came with the scene inline and keeps a websocket open for later changes
    page.wait_for_function("() => viewer.connection && viewer.connection.readyState === 1")


@pytest.mark.slow
def test_static_html_works_from_file_without_a_server(page, static_html, tmp_path):
    requests: list[str] = []
    page.on("request", lambda req: requests.append(req.url))
    page.goto(static_html.as_uri())
    check_viewer(page, tmp_path)
    assert requests and all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests


@pytest.mark.slow
def test_a_skin_scene_shows_its_skin_and_where_each_alternative_enters(page, tmp_path):
    """test_skin's synthetic body entered within 50 mm of a mark, two alternatives: the skin
    (translucent, seen: hiding it changes the picture), a disc per entry, no insertion ball."""
    import nibabel as nib
    from test_skin import TARGET, affine, masks

    from needle_ompl.driver.alternatives import alternatives

    folder = tmp_path / "segmentations"
    folder.mkdir()
    for name, m in masks().items():
        nib.save(nib.Nifti1Image(m.astype(np.uint8), affine()), str(folder / f"{name}.nii.gz"))
    from needle_ompl.cli import main
    from needle_ompl.viz import colours, meshcat_scene, static

    scene_file = tmp_path / "skin.yaml"
    assert main(["scene", "from-segmentation", str(folder), "--obstacle-labels", "aorta", "--target",
                 ",".join(map(str, TARGET)), "--target-direction", "1,0,1", "--entry", "skin",
                 "--insertion=-80,0,-30", "--entry-within", "50", "--out", str(scene_file)]) == 0
    scene = scene_mod.load(scene_file)
    found = alternatives(scene, 2, 25.0, lambda sc: planning.plan(sc, "force", "rgrrt", 0.4, seed=1))
    views = colours.plan_views([(planning.plan_to_dict(r), f"p{i}.json") for i, r in enumerate(found)])
    html = tmp_path / "skin.html"
    static.write_html(html, views, scene, options=meshcat_scene.ViewOptions(frames=0))
    page.goto(html.as_uri())
    browser.wait_for_scene(page, timeout=90)
    tree = browser.scene_objects(page)
    for part in ("surface", "entry_area"):
        skin = tree[f"/meshcat/skin/{part}/<object>"]
        assert skin["type"] == "Mesh" and skin["transparent"] and skin["visible"]
    entries = [p for p in tree if p.startswith("/meshcat/entries/") and p.endswith("/<object>")]
    assert len(entries) == len(found) == 2 and all(tree[p]["type"] == "Mesh" for p in entries)
    assert "/meshcat/markers/insertion/<object>" not in tree
    shot = browser.screenshot(page, tmp_path / "skin.png")
    page.evaluate("() => { viewer.scene_tree.find(['meshcat', 'skin']).object.visible = false; }")
    browser.redraw(page)
    assert changed_pixels(browser.screenshot(page), shot) > 2000  # the skin is seen
    assert page.errors == []
