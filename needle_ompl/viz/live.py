"""The live viewer: a loopback-only meshcat server showing plans until Ctrl-C.

:class:`LiveViewer` (a context manager) starts the server (:mod:`needle_ompl.viz.server`)
while the scene is recorded, replays the scene to it, and stops the server on exit, whatever
the exit: normal, exception, Ctrl-C or SIGTERM (turned into KeyboardInterrupt while
:func:`view_plans` blocks). :func:`view_plans` is what ``needle-ompl view`` and
``needle-ompl plan --view`` call.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import webbrowser
from collections.abc import Mapping, Sequence
from typing import Any, TextIO

from ..scene import Scene
from .colours import PlanView, plan_views
from .meshcat_scene import BuiltScene, Markers, ViewOptions
from .page import commands
from .server import ServerError, ViewerServer, ZmqWindow
from .static import record


class LiveViewer:
    """A server with the scene of ``views`` loaded; ``url`` is where a browser sees it.

    ``port`` 0 = any free loopback port; an explicit busy port raises ServerError.
    """

    def __init__(self, views: Sequence[PlanView], scene: Scene | None = None,
                 markers: Markers | None = None, options: ViewOptions | None = None,
                 port: int = 0, timeout: float = 15.0) -> None:
        self.server = ViewerServer.launch(port)
        try:
            window, self.built = record(views, scene, markers, options)  # while the server boots
            self.server.wait_ready(timeout)
            client = ZmqWindow(self.server.zmq_url)
            try:
                for cmd, path, data in commands(window.tree):
                    client.send_packed(cmd, path, data)
            finally:
                client.close()
        except BaseException:
            self.server.stop()
            raise

    @property
    def url(self) -> str:
        return self.server.web_url

    @property
    def built_scene(self) -> BuiltScene:
        return self.built

    def close(self) -> None:
        self.server.stop()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _has_display() -> bool:
    if sys.platform != "linux":
        return True
    return any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER"))


def _raise_interrupt(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise KeyboardInterrupt


def view_plans(plans: Sequence[Mapping[str, Any]], scene: Scene | None = None, *,
               sources: Sequence[str] | None = None, options: ViewOptions | None = None,
               open_browser: bool = True, hold: float | None = None, port: int = 0,
               out: TextIO | None = None) -> int:
    """Show ``plans`` (plan-file objects) live; block until Ctrl-C/SIGTERM or ``hold`` seconds.

    Prints one line with the URL (stdout unless ``out``), opens a browser when asked and a
    display exists, and always stops the server before returning. ``scene`` supplies
    obstacles and bounds; without it the plans' own insertion and target are drawn.
    Returns 0; ServerError if the server fails or dies.
    """
    out = out or sys.stdout
    srcs = list(sources) if sources is not None else [
        str((p.get("scene") or {}).get("source") or f"plan[{i}]") for i, p in enumerate(plans)]
    views = plan_views(list(zip(plans, srcs, strict=True)), spacing=1.0)
    markers = None if scene is not None else Markers.from_plan(dict(plans[0]))
    previous = signal.getsignal(signal.SIGTERM)
    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, _raise_interrupt)
    viewer = None
    try:
        viewer = LiveViewer(views, scene, markers, options, port)
        stop = "Ctrl-C to stop" if hold is None else f"for {hold:g} s"
        print(f"viewer at {viewer.url} ({stop})", file=out, flush=True)
        if open_browser:
            if _has_display():
                webbrowser.open(viewer.url, new=2)
            else:
                print("no display found: open the URL above in a browser", file=sys.stderr)
        deadline = None if hold is None else time.monotonic() + hold
        while deadline is None or time.monotonic() < deadline:
            if not viewer.server.alive():
                raise ServerError("the viewer server exited unexpectedly")
            time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        if viewer is not None:
            viewer.close()
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    return 0


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
