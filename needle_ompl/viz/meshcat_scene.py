"""Build the meshcat scene of one or more plans: obstacles, markers, heat-mapped needle tubes,
colour bar and legend, and the follow-the-leader insertion animation.

Inputs are in the project's millimetres; this layer alone converts to metres
(:data:`needle_ompl.viz.metres.MM`) for meshcat. The builder works on any
``meshcat.Visualizer`` (live server or the recorder of :mod:`needle_ompl.viz.static`), so the
live viewer and the static HTML show the same scene. Object paths (the viewer's scene tree,
under ``/meshcat`` unless noted)::

    obstacles/NNN_<type>        one per obstacle (drawer chosen by type); a segmentation
    obstacles/NNN_segmentationobstacle/<structure>   has one child per obstacle structure,
                                in its colour (:mod:`needle_ompl.viz.anatomy_colours`)
    image/<sagittal|coronal|axial>   the image's slices through the target (``--image``),
                                textured quads with the image's orientation
    markers/insertion, markers/target[, markers/target_direction][, markers/insertion_direction]
    bounds                      workspace box (line segments)
    plans/<key>/f_perp          tube coloured by f_perp(s) of the final shape (shown first
    plans/<key>/n               unless ``quantity="n"``), tube coloured by n(s)
    plans/<key>/collar          ring in the plan's identity colour (see the legend)
    plans/<key>/peak            bead where the plan's bottleneck f_perp occurs
    insertion/<key>/NNN         animation frames: the shape with the tip at depth (NNN+1)L/K,
                                coloured by its own field (hidden except while playing)
    tree/<key>                  search tree as 1-px lines in the plan's colour, if the plan
                                carries ``tree`` edges (colours.tree_edges) and show_tree
    /Cameras/default/rotated/<object>/hud/colourbar_<quantity>, .../hud/legend   panels
    /needle_ompl_ready          sentinel, sent last: once it exists the scene is complete

The camera frames the plans, the insertion site, the target and the obstacles (within the
workspace); a scene with anatomy (a segmentation obstacle: a whole CT is far larger than the
needle's corridor) frames only the insertion site, the target and the plans, grown by
:data:`CORRIDOR_MARGIN`. Structures a drawer colours itself are named in the legend.

The animation (meshcat ``set_animation``, boolean ``visible`` tracks) starts with the finished
plan for one frame, replays the insertion over ``animation_seconds`` and ends on the finished
plan again. A GUI button "colour by f_perp / n" swaps tubes and colour bars.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np
from meshcat.animation import Animation

from ..anatomy.obstacle import SegmentationObstacle
from ..scene import Scene
from .colours import (
    QUANTITIES,
    ColourScale,
    Frame,
    Markers,
    PlanView,
    Swatch,
    colour_scale,
    colourbar_png,
    hex_colour,
    insertion_frames,
    legend_png,
    map_colours,
    risk_summary,
)
from .image_planes import Plane
from .meshcat_anatomy import draw_plane, draw_segmentation
from .metres import MM
from .shapes import Ball, Shape, obstacle_shape

SENTINEL = "/needle_ompl_ready"
HUD = "/Cameras/default/rotated/<object>/hud"
HUD_DISTANCE = 0.03
"""Panels hang this far (m) in front of the camera, so they follow it and face it."""
HUD_RENDER_ORDER = 10
OBSTACLE_COLOUR = 0xb8b0a8
TARGET_COLOUR = 0x1a9850
"""Green: the target (anatomy takes red for arteries, blue for veins)."""
INSERTION_COLOUR = 0x7b3294
CORRIDOR_MARGIN = 15.0
"""mm around plans and markers framed by the camera in scenes with anatomy."""
LEGEND_STRUCTURES = 16
"""Structures named in the legend at most (the rest: one note)."""


@dataclass(frozen=True)
class ViewOptions:
    """How to draw. Lengths in mm; ``tube_radius`` None = the needle's swept radius."""

    quantity: str = "f_perp"
    cmap: str = "viridis"
    frames: int = 40
    animation_seconds: float = 4.0
    play: bool = False
    tube_radius: float | None = None
    tube_sides: int = 12
    frame_sides: int = 8
    frame_spacing: float = 2.0
    scale_max: float | None = None
    obstacle_opacity: float = 0.45
    show_bounds: bool = True
    show_tree: bool = True
    planes: tuple[Plane, ...] = ()
    """Image slices to draw (:func:`needle_ompl.viz.image_planes.orthogonal_planes`)."""

    def __post_init__(self) -> None:
        if self.quantity not in QUANTITIES:
            raise ValueError(f"quantity must be one of {', '.join(QUANTITIES)}")
        if self.frames < 0 or self.tube_sides < 3 or self.frame_sides < 3:
            raise ValueError("frames >= 0 and tube sides >= 3 required")


@dataclass(frozen=True)
class BuiltScene:
    """What :func:`build_scene` drew: object paths (full, for tests), centre (mm), seconds,
    the box the camera frames (low, high; mm) and the legend's structures (name, RGB 0-255)."""

    paths: tuple[str, ...]
    centre: np.ndarray
    animation_seconds: float
    scales: dict[str, ColourScale] = field(default_factory=dict)
    box: tuple[np.ndarray, np.ndarray] | None = None
    structures: tuple[tuple[str, tuple[int, int, int]], ...] = ()


# --------------------------------------------------------------------------------------------
# Geometry


def tube_mesh(points: np.ndarray, radius: float, colours: np.ndarray | None = None,
              sides: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Sweep a circle of ``radius`` along (N,3) ``points`` (parallel-transport frame, no twist).

    Returns float32 vertices (N*sides, 3), uint32 faces and the per-point ``colours`` (N,3)
    repeated per ring vertex. Units are whatever ``points`` and ``radius`` use.
    """
    p = np.asarray(points, float)
    t = np.gradient(p, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normals = np.empty_like(p)
    v = np.cross(t[0], ref)
    normals[0] = v / np.linalg.norm(v)
    for i in range(1, len(p)):
        v = normals[i - 1] - np.dot(normals[i - 1], t[i]) * t[i]
        normals[i] = v / max(np.linalg.norm(v), 1e-300)
    binormals = np.cross(t, normals)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * normals[:, None, :]
            + np.sin(ang)[None, :, None] * binormals[:, None, :])
    verts = (p[:, None, :] + radius * ring).reshape(-1, 3).astype(np.float32)
    i, j = np.meshgrid(np.arange(len(p) - 1), np.arange(sides), indexing="ij")
    a, b = i * sides + j, i * sides + (j + 1) % sides
    c, d = a + sides, b + sides
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([b, c, d], -1).reshape(-1, 3)]).astype(np.uint32)
    col = None if colours is None else np.repeat(np.asarray(colours, np.float32), sides, axis=0)
    return verts, faces, col


def _pose(position_mm: np.ndarray, axis: np.ndarray | None = None) -> np.ndarray:
    """Translation to ``position_mm`` (in m), rotating three.js's +y onto ``axis``."""
    T = tf.translation_matrix(np.asarray(position_mm, float) * MM)
    if axis is not None:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        y = np.array([0.0, 1.0, 0.0])
        w = np.cross(y, a)
        angle = float(np.arctan2(np.linalg.norm(w), np.dot(y, a)))
        if np.linalg.norm(w) < 1e-12:
            w = np.array([1.0, 0.0, 0.0])
        T = T @ tf.rotation_matrix(angle, w)
    return T


def _arrow(vis: Any, start: np.ndarray, direction: np.ndarray, length: float, radius: float,
           colour: int) -> None:
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    mat = g.MeshLambertMaterial(color=colour)
    shaft = 0.75 * length
    vis["shaft"].set_object(g.Cylinder(shaft * MM, radius * MM), mat)
    vis["shaft"].set_transform(_pose(start + d * shaft / 2, d))
    vis["head"].set_object(g.Cylinder(0.25 * length * MM, radiusTop=0.0, radiusBottom=2.2 * radius * MM), mat)
    vis["head"].set_transform(_pose(start + d * (shaft + 0.125 * length), d))


# --------------------------------------------------------------------------------------------
# Obstacles: drawn from their shape, or by the drawer of their type (segmentations: the
# anatomy drawer; other packages may register more)


ObstacleDrawer = Callable[[Any, Any, float], Sequence[Swatch] | None]
"""drawer(vis, obstacle, opacity): draw one obstacle (mm) at the node ``vis``; it may return
legend rows (name, RGB 0-255) for what it drew in its own colours."""
_DRAWERS: dict[type, ObstacleDrawer] = {SegmentationObstacle: draw_segmentation}


def register_obstacle_drawer(kind: type, drawer: ObstacleDrawer) -> None:
    """Draw obstacles of class ``kind`` (and subclasses) with ``drawer``."""
    _DRAWERS[kind] = drawer


def obstacle_drawer(obstacle: Any) -> ObstacleDrawer | None:
    """The drawer of the nearest registered class, else one drawing the obstacle's shape
    (:func:`needle_ompl.viz.shapes.obstacle_shape`); None when it has no drawable shape."""
    for cls in type(obstacle).__mro__:
        if cls in _DRAWERS:
            return _DRAWERS[cls]
    shape = obstacle_shape(obstacle)
    if shape is None:
        return None
    return lambda vis, _ob, opacity: draw_shape(vis, shape, opacity)


def draw_shape(vis: Any, shape: Shape, opacity: float) -> None:
    """A ball or a triangle mesh (mm), in the obstacle colour, transparent when opacity < 1."""
    material = g.MeshLambertMaterial(color=OBSTACLE_COLOUR, opacity=opacity, transparent=opacity < 1,
                                     depthWrite=opacity >= 1)
    if isinstance(shape, Ball):
        vis.set_object(g.Sphere(shape.radius * MM), material)
        vis.set_transform(tf.translation_matrix(shape.center * MM))
    else:
        vis.set_object(g.TriangularMeshGeometry(shape.vertices * MM, shape.faces.astype(np.uint32)),
                       material)


# --------------------------------------------------------------------------------------------
# The scene


def plan_key(index: int, view: PlanView) -> str:
    """Scene-tree-safe name of plan ``index``: ``p<index>_<label>``."""
    safe = "".join(c if c.isalnum() else "_" for c in view.label).strip("_")[:24] or "plan"
    return f"p{index}_{safe}"


def _tube(vis: Any, points_mm: np.ndarray, colours: np.ndarray, radius: float, sides: int) -> None:
    verts, faces, col = tube_mesh(np.asarray(points_mm) * MM, radius * MM, colours, sides)
    vis.set_object(g.TriangularMeshGeometry(verts, faces, color=col),
                   g.MeshLambertMaterial(vertexColors=True))


def _content_box(views: Sequence[PlanView], scene: Scene | None,
                 markers: Markers) -> tuple[np.ndarray, np.ndarray]:
    span = float(np.linalg.norm(markers.target - markers.insertion))
    pts = [v.points for v in views] + [markers.insertion[None], markers.target[None]]
    if markers.target_direction is not None:
        d = markers.target_direction
        pts.append((markers.target + 0.12 * span * d / np.linalg.norm(d))[None])
    obstacles = scene.obstacles if scene is not None else ()
    if any(isinstance(ob, SegmentationObstacle) for ob in obstacles):  # anatomy: the corridor
        allp = np.vstack(pts)
        return allp.min(axis=0) - CORRIDOR_MARGIN, allp.max(axis=0) + CORRIDOR_MARGIN
    for ob in obstacles:
        shape = obstacle_shape(ob)
        if shape is not None:  # framed within the planning workspace
            pts.append(np.clip(shape.extent(), scene.bounds_low, scene.bounds_high))
    allp = np.vstack(pts)
    return allp.min(axis=0), allp.max(axis=0)


def _camera(vis: Any, lo: np.ndarray, hi: np.ndarray, axis: np.ndarray) -> None:
    """Look at the centre (the origin after centring) from the side of the insertion axis."""
    a = axis / max(np.linalg.norm(axis), 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    side = np.array([0.66, -0.75, 0.0]) if abs(a[2]) > 0.7 else np.cross(a, up)
    side = side - np.dot(side, a) * a
    direction = side / np.linalg.norm(side) + 0.35 * up
    direction /= np.linalg.norm(direction)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) * MM
    x, y, z = direction * max(radius, 1e-3) / np.sin(np.radians(37.5)) * 0.98
    vis["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])


def _panel(vis: Any, png: bytes, aspect: float, height: float, centre: tuple[float, float]) -> None:
    """A textured card ``height`` m tall at camera-space (x, y), facing the camera, drawn after
    everything else (the node's group ``renderOrder``: a translucent surface around the camera
    would otherwise veil it)."""
    tex = g.ImageTexture(g.PngImage(png))
    card = g.Box([height * aspect, height, 1e-5])
    vis.set_object(card, g.MeshBasicMaterial(map=tex, transparent=True, depthTest=False, side=0))
    vis.set_transform(tf.translation_matrix([centre[0], centre[1], -HUD_DISTANCE]))
    vis.window.send(_RawCommand({"type": "set_property", "path": vis.path.lower(),  # keeps the case
                                 "property": "renderOrder", "value": HUD_RENDER_ORDER}))


def _switch_control(keys: Sequence[str]) -> dict[str, Any]:
    """A meshcat ``set_control`` button swapping the f_perp and n tubes and colour bars."""
    pairs = [[["meshcat", "plans", k, "f_perp"], ["meshcat", "plans", k, "n"]] for k in keys]
    hud = [p for p in HUD.split("/") if p]
    pairs.append([hud + ["colourbar_f_perp"], hud + ["colourbar_n"]])
    js = ("() => { const t = viewer.scene_tree; const pairs = " + json.dumps(pairs) + ";"
          " const f = !t.find(pairs[0][0]).object.visible;"
          " for (const [a, b] of pairs) { t.find(a).set_property('visible', f);"
          " t.find(b).set_property('visible', !f); } viewer.set_dirty(); }")
    return {"type": "set_control", "name": "colour by f_perp / n", "callback": js, "path": ""}


def build_scene(vis: Any, views: Sequence[PlanView], scene: Scene | None = None,
                markers: Markers | None = None, options: ViewOptions | None = None) -> BuiltScene:
    """Draw everything on ``vis`` (a ``meshcat.Visualizer``) and send the sentinel last.

    ``scene`` supplies obstacles, bounds and markers; without it ``markers`` (or the first
    plan's own fields) give the insertion site and target. Returns the drawn object paths.
    """
    opt = options or ViewOptions()
    if not views and scene is None:
        raise ValueError("nothing to draw")
    if markers is None:
        markers = Markers.from_scene(scene) if scene is not None else Markers.from_plan(dict(views[0].plan))
    radius = opt.tube_radius or markers.tube_radius
    paths: list[str] = []

    def node(path: str) -> Any:
        paths.append(path if path.startswith("/") else "/meshcat/" + path)
        return vis[path]

    lo, hi = _content_box(views, scene, markers)
    centre = 0.5 * (lo + hi)
    vis.set_transform(tf.translation_matrix(-centre * MM))
    vis["/Background"].set_property("visible", False)  # meshcat 0.3.2's gradient renders black
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    _camera(vis, lo, hi, markers.target - markers.insertion)

    swatches: list[Swatch] = []
    for i, ob in enumerate(scene.obstacles if scene is not None else ()):
        drawer = obstacle_drawer(ob)
        if drawer is not None:
            path = f"obstacles/{i:03d}_{type(ob).__name__.lower()}"
            rows = drawer(node(path), ob, opt.obstacle_opacity)
            swatches += [r for r in rows or () if r not in swatches]
    for plane in opt.planes:
        draw_plane(node(f"image/{plane.name}"), plane)
    if scene is not None and opt.show_bounds:
        b0, b1 = scene.bounds_low, scene.bounds_high
        corners = np.array([[x, y, z] for x in (b0[0], b1[0]) for y in (b0[1], b1[1])
                            for z in (b0[2], b1[2])])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        seg = np.array([corners[e] for ab in edges for e in ab]).T * MM
        node("bounds").set_object(g.LineSegments(g.PointsGeometry(seg.astype(np.float32)),
                                                 g.LineBasicMaterial(color=0x8890a0)))
    mark = max(1.2, 1.3 * radius)
    node("markers/insertion").set_object(g.Sphere(max(markers.insertion_tolerance, mark) * MM),
                                         g.MeshLambertMaterial(color=INSERTION_COLOUR))
    vis["markers/insertion"].set_transform(tf.translation_matrix(markers.insertion * MM))
    node("markers/target").set_object(g.Sphere(mark * 1.3 * MM), g.MeshLambertMaterial(color=TARGET_COLOUR))
    vis["markers/target"].set_transform(tf.translation_matrix(markers.target * MM))
    span = float(np.linalg.norm(markers.target - markers.insertion))
    if markers.target_direction is not None:
        _arrow(node("markers/target_direction"), markers.target, markers.target_direction, 0.12 * span,
               0.35 * mark, TARGET_COLOUR)
    if markers.insertion_direction is not None:
        _arrow(node("markers/insertion_direction"), markers.insertion, markers.insertion_direction,
               0.12 * span, 0.35 * mark, INSERTION_COLOUR)

    frames = [insertion_frames(v, opt.frames, opt.frame_spacing) for v in views] if opt.frames else []
    scales = {q: colour_scale(q, views, frames if q == opt.quantity else (), opt.cmap,
                              opt.scale_max if q == opt.quantity else None) for q in QUANTITIES}
    keys = [plan_key(i, v) for i, v in enumerate(views)]
    for i, (key, v) in enumerate(zip(keys, views, strict=True)):
        for q in QUANTITIES:
            colours = map_colours(v.field(q), scales[q])
            _tube(node(f"plans/{key}/{q}"), v.points, colours, radius, opt.tube_sides)
            if q != opt.quantity:
                vis[f"plans/{key}/{q}"].set_property("visible", False)
        s_col = v.length * (0.42 + 0.07 * i)
        tangent = v.point_at(s_col + 0.5) - v.point_at(s_col - 0.5)
        node(f"plans/{key}/collar").set_object(g.Cylinder(2.5 * radius * MM, 1.9 * radius * MM),
                                               g.MeshLambertMaterial(color=hex_colour(v.colour)))
        vis[f"plans/{key}/collar"].set_transform(_pose(v.point_at(s_col), tangent))
        node(f"plans/{key}/peak").set_object(g.Sphere(1.7 * radius * MM),
                                             g.MeshLambertMaterial(color=0xffffff, opacity=0.55))
        vis[f"plans/{key}/peak"].set_transform(tf.translation_matrix(v.point_at(v.peak.s) * MM))
        if v.tree is not None and opt.show_tree:
            seg = v.tree.reshape(-1, 3).T * MM
            node(f"tree/{key}").set_object(g.LineSegments(g.PointsGeometry(seg.astype(np.float32)),
                                                          g.LineBasicMaterial(color=hex_colour(v.colour))))
    seconds = _animate(vis, node, keys, frames, scales[opt.quantity], radius, opt)

    for q in QUANTITIES:
        png, aspect = colourbar_png(scales[q])
        bar_h = 1.0 * HUD_DISTANCE
        _panel(node(f"{HUD}/colourbar_{q}"), png, aspect, bar_h,
               (1.15 * HUD_DISTANCE - aspect * bar_h / 2, -0.05 * HUD_DISTANCE))
        if q != opt.quantity:
            vis[f"{HUD}/colourbar_{q}"].set_property("visible", False)
    entries = [(v.label, v.colour, f"peak f\u22a5 {v.peak.cost:.3g} mN/mm, L {v.length:.1f} mm, "
                f"n(0) {v.n[0]:.4g} mN" + (f"; {r}" if (r := risk_summary(v.plan)) else "")) for v in views]
    notes = ["tube: needle + clearance, coloured by its force", "collar: plan colour; bead: peak f\u22a5"]
    if frames:
        notes.append("Open Controls > Animations > play: insertion")
    if len(swatches) > LEGEND_STRUCTURES:
        notes.append(f"... and {len(swatches) - LEGEND_STRUCTURES} more (Open Controls > obstacles)")
    if opt.planes:
        lo_w, hi_w = opt.planes[0].window
        notes.append(f"image slices through the target, grey {lo_w:g}..{hi_w:g}")
    shown = swatches[:LEGEND_STRUCTURES]
    png, aspect = legend_png(entries, notes, swatches=shown)
    legend_h = 0.05 * HUD_DISTANCE * (2 * len(entries) + len(shown) + len(notes) + 0.5)
    _panel(node(f"{HUD}/legend"), png, aspect, legend_h,
           (-1.15 * HUD_DISTANCE + legend_h * aspect / 2, 0.72 * HUD_DISTANCE - legend_h / 2))
    if views:
        vis.window.send(_RawCommand(_switch_control(keys)))
    node(SENTINEL).set_object(g.Box([1e-6] * 3), g.MeshBasicMaterial(opacity=0.0, transparent=True))
    return BuiltScene(tuple(paths), centre, seconds, scales, (lo, hi), tuple(swatches))


def _animate(vis: Any, node: Callable[[str], Any], keys: Sequence[str], frames: Sequence[Sequence[Frame]],
             scale: ColourScale, radius: float, opt: ViewOptions) -> float:
    """Frame tubes (hidden) plus boolean visibility tracks; returns the duration (s)."""
    if not frames or not opt.frames:
        return 0.0
    K = opt.frames
    fps = K / max(opt.animation_seconds, 1e-3)
    anim = Animation(default_framerate=fps)
    for key, fs in zip(keys, frames, strict=True):
        for k, fr in enumerate(fs):
            path = f"insertion/{key}/{k:03d}"
            if len(fr.points) >= 2:
                colours = map_colours(fr.field(scale.quantity), scale)
                _tube(node(path), fr.points, colours, radius, opt.frame_sides)
                vis[path].set_property("visible", False)
            for t, visible in ((0, False), (k + 1, True), (k + 2, False)):
                with anim.at_frame(vis, t) as f:
                    f[path].set_property("visible", "boolean", visible)
    for t, visible in ((0, True), (1, False), (K + 1, True)):
        with anim.at_frame(vis, t) as f:
            f["plans"].set_property("visible", "boolean", visible)
    vis.set_animation(anim, play=opt.play, repetitions=1)
    return (K + 1) / fps


class _RawCommand:
    """A ready-made meshcat command (a dict with ``type`` and ``path``) for window.send."""

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data

    def lower(self) -> dict[str, Any]:
        return self.data
