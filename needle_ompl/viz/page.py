"""A meshcat scene tree of packed commands, and the self-contained page that replays it.

- :func:`apply_command` records one packed meshcat command in a ``meshcat.servers.tree``
  scene tree with the server's rules (plus ``set_control`` GUI buttons, which the stock
  server rejects, kept under :data:`CONTROLS_NODE`);
- :func:`commands` walks a tree in replay order;
- :func:`html_page` is meshcat's viewer script (three.js included) plus those commands as
  base64, applied synchronously in order: the scene is complete when the page's scripts
  have run, with no server (``file://``). Given ``websocket_version``, the page then also
  connects to the live server it came from, saying which scene version it already holds.

Light on purpose (no numpy): the viewer server's child process imports it.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CONTROLS_NODE = "needle_ompl_controls"
"""Top-level scene-tree node whose properties hold ``set_control`` commands, in order."""
SCENE_COMMANDS = ("set_transform", "set_object", "delete", "set_property", "set_animation", "set_control")


def apply_command(tree: Any, cmd: str, path: list[str], data: bytes) -> None:
    """Record one packed command (``cmd`` in :data:`SCENE_COMMANDS`) at ``path`` in ``tree``.

    The same rules as meshcat's server (set_object resets the node's properties; delete of
    the root clears everything), plus ``set_control`` kept under :data:`CONTROLS_NODE`.
    """
    from meshcat.servers.tree import find_node

    if cmd == "set_control":
        find_node(tree, [CONTROLS_NODE]).properties.append(data)
    elif cmd == "set_transform":
        find_node(tree, path).transform = data
    elif cmd == "set_object":
        node = find_node(tree, path)
        node.object = data
        node.properties = []
    elif cmd == "set_property":
        find_node(tree, path).properties.append(data)
    elif cmd == "set_animation":
        find_node(tree, path).animation = data
    elif cmd == "delete":
        if path:
            find_node(tree, path[:-1]).pop(path[-1], None)
        else:
            tree.clear()
            tree.object, tree.properties, tree.transform, tree.animation = None, [], None, None
    else:
        raise ValueError(f"unknown meshcat command {cmd!r}")


def commands(tree: Any) -> Iterator[tuple[str, str, bytes]]:
    """(type, path, packed) of every recorded command in replay order (meshcat's walk)."""

    def walk(node: Any, path: tuple[str, ...]) -> Iterator[tuple[str, str, bytes]]:
        where = "/" + "/".join(path)
        if node.object is not None:
            yield "set_object", where, node.object
        kind = "set_control" if path == (CONTROLS_NODE,) else "set_property"
        for prop in node.properties:
            yield kind, where, prop
        if node.transform is not None:
            yield "set_transform", where, node.transform
        if node.animation is not None:
            yield "set_animation", where if path else "", node.animation
        for name, child in node.items():
            yield from walk(child, (*path, name))

    yield from walk(tree, ())


def html_page(tree: Any, title: str = "needle-ompl", websocket_version: int | None = None) -> str:
    """A standalone page replaying ``tree``: meshcat's viewer script plus the commands.

    With ``websocket_version`` the page connects to ``ws://<its host>/?v=<version>`` after
    replaying, so the live server sends only what changed after that version.
    """
    from meshcat.servers.zmqserver import VIEWER_ROOT

    script = (Path(VIEWER_ROOT) / "main.min.js").read_text()
    blobs = ",\n".join('"' + base64.b64encode(data).decode("ascii") + '"' for _, _, data in commands(tree))
    connect = ("" if websocket_version is None else
               f"viewer.connect(`ws://${{location.host}}/?v={json.dumps(int(websocket_version))}`);")
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{html.escape(title)}</title>
<link rel="icon" href="data:,">
<style>
body {{ margin: 0; background: linear-gradient(#fbfbfd, #c9ced8); }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{script}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  const commands = [
{blobs}
  ];
  for (const b64 of commands) {{
    const raw = atob(b64);
    const bytes = new Uint8Array(raw.length);
    for (let i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
    viewer.handle_command_bytearray(bytes);
  }}
}})();
{connect}
</script>
</body>
</html>
"""
