"""Record a meshcat scene without a server and write it as one self-contained HTML file.

:class:`RecordingWindow` stands in for meshcat's ZMQ window: every command is packed exactly
as it would be sent and kept in a scene tree with the server's rules
(:func:`needle_ompl.viz.page.apply_command`), so the same recording can be replayed to a live
server (:func:`needle_ompl.viz.page.commands`) or embedded in a page.

:func:`write_html` writes that page (:func:`needle_ompl.viz.page.html_page`): meshcat's
``main.min.js`` (three.js included) and the commands inline, so it works from ``file://``
with no server, and, as on the live page, ``viewer`` is a global.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..scene import Scene
from ..validate import created_folder
from .colours import PlanView
from .meshcat_scene import BuiltScene, Markers, ViewOptions, build_scene
from .page import apply_command, html_page


class RecordingWindow:
    """A meshcat window that records packed commands in a scene tree instead of sending."""

    def __init__(self) -> None:
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()

    def send(self, command: Any) -> None:
        data = command.lower()
        path = [p for p in str(data.get("path", "")).split("/") if p]
        apply_command(self.tree, data["type"], path, pack(data))


def pack(data: Any) -> bytes:
    """msgpack bytes of a lowered meshcat command, as ``umsgpack.packb`` makes them.

    Uses the C ``msgpack`` package when installed (10x faster on big meshes).
    """
    import umsgpack

    try:
        import msgpack
    except ImportError:
        return umsgpack.packb(data)

    def ext(obj: Any) -> Any:
        if isinstance(obj, umsgpack.Ext):
            return msgpack.ExtType(obj.type, obj.data)
        raise TypeError(f"cannot pack {type(obj).__name__}")

    return msgpack.packb(data, default=ext, use_bin_type=True)


def record(views: Sequence[PlanView], scene: Scene | None = None, markers: Markers | None = None,
           options: ViewOptions | None = None) -> tuple[RecordingWindow, BuiltScene]:
    """Build the scene into a recorder; returns (recorder, what was drawn)."""
    import meshcat

    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    built = build_scene(vis, views, scene, markers, options)
    return window, built


def write_atomic(path: str | Path, text: str, field: str = "--html") -> int:
    """Write ``text`` through a temporary file in the same folder and rename; returns bytes."""
    path = Path(path)
    data = text.encode("utf-8")
    with created_folder(path.parent, field):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return len(data)


def write_html(out: str | Path, views: Sequence[PlanView], scene: Scene | None = None,
               markers: Markers | None = None, options: ViewOptions | None = None,
               title: str = "needle-ompl") -> tuple[int, BuiltScene]:
    """Record the scene and write the page atomically; returns (size in bytes, what was drawn)."""
    window, built = record(views, scene, markers, options)
    return write_atomic(out, html_page(window.tree, title)), built
