"""Drive a headless Chromium at a viewer page: wait for the scene, inspect it, take pictures.

Used by the browser tests, the viewer benchmark (``scripts/bench_viewer.py``) and to make the
screenshots under ``docs/``. Needs the ``playwright`` Python package (the ``test`` extra) and a
Chromium binary; it never downloads a browser: :func:`chromium_path` looks for
``$NEEDLE_OMPL_CHROMIUM``, then ``chromium`` / ``chromium-browser`` on ``PATH``.

Works the same on the live viewer (``http://127.0.0.1:PORT/static/``) and on a static page
(``file://...html``): ``viewer`` is a global on both, and the scene is complete once the
sentinel :data:`needle_ompl.viz.meshcat_scene.SENTINEL`, sent last, is in the scene tree.
"""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .meshcat_scene import SENTINEL

CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")
"""Headless flags: WebGL still renders (SwiftShader); no network chatter of its own."""
VIEWPORT = {"width": 1280, "height": 800}

_SCENE_READY_JS = """p => { if (typeof viewer === 'undefined') return false;
  const n = viewer.scene_tree.find(p.split('/').filter(Boolean));
  return !!(n && n.object && n.object.children.length > 0); }"""
_TWO_FRAMES_JS = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"
_WALK_JS = """() => { const out = {};
  const walk = (node, path) => {
    const o = node.object, mat = o.material;
    out[path] = {type: o.type, visible: o.visible, children: Object.keys(node.children).length,
                 vertexColors: !!(mat && mat.vertexColors), transparent: !!(mat && mat.transparent),
                 textured: !!(mat && mat.map)};
    for (const [k, c] of Object.entries(node.children)) walk(c, path + '/' + k); };
  walk(viewer.scene_tree, ''); return out; }"""


def chromium_path() -> str | None:
    """The Chromium binary to drive, or None when none is installed."""
    env = os.environ.get("NEEDLE_OMPL_CHROMIUM")
    if env:
        return env
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def launch(playwright: Any, executable: str | None = None) -> Any:
    """A headless Chromium (``playwright.chromium.launch``) on the system binary."""
    path = executable or chromium_path()
    if path is None:
        raise RuntimeError("no chromium found (install Debian's chromium or set NEEDLE_OMPL_CHROMIUM)")
    return playwright.chromium.launch(executable_path=path, args=list(CHROMIUM_ARGS), headless=True)


def wait_for_scene(page: Any, timeout: float = 60.0) -> None:
    """Block until the sentinel is in the scene tree, then until two frames have rendered."""
    sentinel = SENTINEL.strip("/")
    page.wait_for_function(_SCENE_READY_JS, arg=sentinel, timeout=timeout * 1000, polling=50)
    page.evaluate(_TWO_FRAMES_JS)


def redraw(page: Any) -> None:
    """Mark the scene dirty and wait two frames (after changing it from JavaScript)."""
    page.evaluate("() => viewer.set_dirty()")
    page.evaluate(_TWO_FRAMES_JS)


def scene_objects(page: Any) -> dict[str, dict[str, Any]]:
    """Every node of the viewer's scene tree: path -> {type, visible, children, vertexColors,
    transparent, textured}; an object drawn at P (set_object) is at ``P/<object>``."""
    return page.evaluate(_WALK_JS)


def seek_animation(page: Any, seconds: float) -> float:
    """Pause the insertion animation at ``seconds``; returns the animation's duration (s)."""
    duration = page.evaluate("""t => { const a = viewer.animator; a.play(); a.pause(); a.seek(t);
      return Math.max(0, ...a.actions.map(x => x._clip.duration)); }""", seconds)
    redraw(page)
    return float(duration)


def press_control(page: Any, name: str) -> None:
    """Press the GUI button ``name`` (a meshcat ``set_control``)."""
    page.evaluate("n => viewer.gui_controllers[n].fire()", name)
    redraw(page)


def screenshot(page: Any, path: str | Path | None = None) -> np.ndarray:
    """The page as an (H, W, 3) uint8 array; also written as PNG to ``path`` if given."""
    import io

    from PIL import Image

    png = page.screenshot(path=None if path is None else str(path))
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def as_foreground_job() -> None:
    """In the child before exec: SIGINT as a terminal's foreground job has it. A caller that
    was itself started in the background (``cmd &`` in a script, nohup) ignores SIGINT, and an
    ignored signal stays ignored across exec, so Ctrl-C would never reach the command."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(args: Sequence[str], timeout: float = 60.0) -> tuple[subprocess.Popen, str]:
    """Run ``needle-ompl ARGS`` in its own session (so a caller can signal its process group
    like a terminal's Ctrl-C) without a display; returns (process, URL) once it printed the
    viewer's URL. Raises RuntimeError (after killing it) if none appears within ``timeout`` s.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER")}
    proc = subprocess.Popen([sys.executable, "-m", "needle_ompl.cli", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env,
                            preexec_fn=as_foreground_job)
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    out = b""
    chunk = b"..."
    while (match := re.search(rb"http://127\.0\.0\.1:\d+/static/", out)) is None:
        if not chunk or time.monotonic() > deadline:  # end of output, or too late
            proc.kill()
            _, err = proc.communicate()
            raise RuntimeError(f"needle-ompl printed no viewer URL: {out!r} {err.decode(errors='replace')}")
        ready, _, _ = select.select([proc.stdout], [], [], 0.05)
        if ready:
            chunk = os.read(proc.stdout.fileno(), 4096)
            out += chunk
    return proc, match.group().decode()


def start_view(plans: Sequence[str | Path], *extra: str,
               timeout: float = 60.0) -> tuple[subprocess.Popen, str]:
    """``needle-ompl view PLANS --no-browser EXTRA`` via :func:`start_cli`."""
    return start_cli(["view", *map(str, plans), "--no-browser", *extra], timeout)
