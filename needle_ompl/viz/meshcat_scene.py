"""Build the meshcat scene of one or more plans: obstacles, markers, heat-mapped needle tubes,
colour bar and legend, and the follow-the-leader insertion animation.

Inputs are in the project's millimetres; this layer alone converts to metres
(:data:`needle_ompl.viz.metres.MM`) for meshcat. The builder works on any
``meshcat.Visualizer`` (live server or the recorder of :mod:`needle_ompl.viz.static`), so the
live viewer and the static HTML show the same scene. Object paths (the viewer's scene tree,
under ``/meshcat`` unless noted)::

    obstacles/NNN_<type>        one per obstacle (drawer chosen by type,
                                :mod:`needle_ompl.viz.meshcat_obstacles`); a segmentation
    obstacles/NNN_segmentationobstacle/<structure>   has one child per obstacle structure,
                                in its colour (:mod:`needle_ompl.viz.anatomy_colours`)
    skin/surface[, skin/entry_area]   a skin-entry scene's body surface, light and mostly
                                transparent (:mod:`needle_ompl.viz.meshcat_skin`)
    image/<sagittal|coronal|axial>   the image's slices through the target (``--image``),
                                translucent textured quads with the image's orientation,
                                cropped to the framed box grown by ``image_margin``; only
                                the axial one visible at first (``image_shown``)
    markers/insertion, markers/target[, markers/target_direction][, markers/insertion_direction]
                                (no insertion ball in a skin-entry scene: its insertion site
                                is only the skin's reference point)
    bounds                      workspace box (line segments; hidden in a skin-entry scene)
    plans/<key>/f_perp          tube coloured by f_perp(s) of the final shape (shown first
    plans/<key>/n               unless ``quantity="n"``), tube coloured by n(s)
    plans/<key>/collar          ring in the plan's identity colour (see the legend)
    plans/<key>/peak            bead where the plan's bottleneck f_perp occurs
    entries/<key>               skin-entry scenes: a disc in the plan's colour on the skin
                                where the plan enters (its recorded ``entry``)
    insertion/<key>/NNN         animation frames: the shape with the tip at depth (NNN+1)L/K,
                                coloured by its own field (hidden except while playing)
    tree/<key>                  search tree as 1-px lines in the plan's colour, if the plan
                                carries ``tree`` edges (colours.tree_edges) and show_tree
    /Cameras/default/rotated/<object>/hud/colourbar_<quantity>, .../hud/legend   panels
    /needle_ompl_ready          sentinel, sent last: once it exists the scene is complete

The camera frames the plans, the insertion site, the target and the obstacles (within the
workspace); a scene with anatomy (a segmentation obstacle, or entry through the skin: a whole
CT is far larger than the needle's corridor) frames only the insertion site, the target and
the plans, grown by :data:`CORRIDOR_MARGIN` (:mod:`needle_ompl.viz.framing`). It looks from
the side of the insertion axis; raised 45 degrees and turned toward outside the body at the
entry when the axial slice is shown or the needle enters through the skin.
Structures a drawer colours itself are named in the legend; in a skin-entry scene (whose
needle can reach the whole body) anatomy is drawn within the framed box grown by
:data:`ANATOMY_MARGIN`, and the plans are ranked as alternatives
(:mod:`needle_ompl.viz.alternative_views`: ``alternative k: cost`` in the legend).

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

from ..scene import Scene
from .alternative_views import entry_point, rank_alternatives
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
from .framing import CORRIDOR_MARGIN as CORRIDOR_MARGIN  # re-exported
from .framing import SKIN_DISTANCE, content_box, insertion_axis, is_skin_scene, outward, place_camera
from .image_planes import Plane, crop_plane
from .meshcat_anatomy import draw_plane
from .meshcat_obstacles import OBSTACLE_COLOUR as OBSTACLE_COLOUR  # re-exported
from .meshcat_obstacles import ObstacleDrawer as ObstacleDrawer
from .meshcat_obstacles import draw_shape as draw_shape
from .meshcat_obstacles import obstacle_drawer, takes_box
from .meshcat_obstacles import register_obstacle_drawer as register_obstacle_drawer
from .meshcat_skin import SKIN_OPACITY, SKIN_VOXEL, SkinSurface, draw_entry, draw_skin, skin_surface
from .metres import MM

SENTINEL = "/needle_ompl_ready"
HUD = "/Cameras/default/rotated/<object>/hud"
HUD_DISTANCE = 0.03
"""Panels hang this far (m) in front of the camera, so they follow it and face it."""
HUD_RENDER_ORDER = 10
TARGET_COLOUR = 0x1a9850
"""Green: the target (anatomy takes red for arteries, blue for veins)."""
INSERTION_COLOUR = 0x7b3294
LEVEL_VIEW, RAISED_VIEW = 0.35, 1.0
"""Camera rise (:func:`needle_ompl.viz.framing.place_camera`): about 19 degrees; 45 degrees in
a skin-entry scene or when the axial image slice is shown (then also turned toward outside
the body at the entry: the skin's outward normal, or back along the insertion axis)."""
ANATOMY_MARGIN = 25.0
"""mm: a skin-entry scene draws its obstacle anatomy within the framed box grown by this."""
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
    """Image slices to draw (:func:`needle_ompl.viz.image_planes.orthogonal_planes`), each
    cropped to the framed box grown by ``image_margin`` (mm)."""
    image_margin: float = 20.0
    image_opacity: float = 0.75
    image_shown: tuple[str, ...] | None = ("axial",)
    """Names of the slices visible at first (None: all); the others are switched on under
    Open Controls > Scene > meshcat > image."""
    show_skin: bool = True
    skin_voxel: float = SKIN_VOXEL
    skin_opacity: float = SKIN_OPACITY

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
    views: tuple[PlanView, ...] = ()
    """The plans as drawn: alternatives of a skin-entry scene ranked (:mod:`.alternative_views`)."""
    planes: tuple[Plane, ...] = ()
    """The image slices as drawn (cropped)."""
    skin: SkinSurface | None = None
    legend: tuple[tuple[str, tuple[int, int, int], str], ...] = ()
    """The legend's plan rows, top to bottom: (heading, identity colour, detail)."""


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
# The scene


def plan_key(index: int, view: PlanView) -> str:
    """Scene-tree-safe name of plan ``index``: ``p<index>_<label>``."""
    safe = "".join(c if c.isalnum() else "_" for c in view.label).strip("_")[:24] or "plan"
    return f"p{index}_{safe}"


def _tube(vis: Any, points_mm: np.ndarray, colours: np.ndarray, radius: float, sides: int) -> None:
    verts, faces, col = tube_mesh(np.asarray(points_mm) * MM, radius * MM, colours, sides)
    vis.set_object(g.TriangularMeshGeometry(verts, faces, color=col),
                   g.MeshLambertMaterial(vertexColors=True))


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
    skin = is_skin_scene(scene)
    views = rank_alternatives(views) if skin else list(views)
    paths: list[str] = []

    def node(path: str) -> Any:
        paths.append(path if path.startswith("/") else "/meshcat/" + path)
        return vis[path]

    lo, hi = content_box(views, scene, markers)
    centre = 0.5 * (lo + hi)
    vis.set_transform(tf.translation_matrix(-centre * MM))
    vis["/Background"].set_property("visible", False)  # meshcat 0.3.2's gradient renders black
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    axis = insertion_axis(views, scene, markers)
    raised = skin or any(p.name == "axial" and (opt.image_shown is None or "axial" in opt.image_shown)
                         for p in opt.planes)  # look down onto the axial slice and the skin
    outside = outward(views) if skin else None
    if raised and outside is None:
        outside = -axis / max(float(np.linalg.norm(axis)), 1e-12)
    place_camera(vis, lo, hi, axis, outside, RAISED_VIEW if raised else LEVEL_VIEW,
                 SKIN_DISTANCE if skin else 1.0)

    swatches: list[Swatch] = []
    clip = (lo - ANATOMY_MARGIN, hi + ANATOMY_MARGIN)
    for i, ob in enumerate(scene.obstacles if scene is not None else ()):
        drawer = obstacle_drawer(ob)
        if drawer is not None:
            path = f"obstacles/{i:03d}_{type(ob).__name__.lower()}"
            within = {"box": clip} if skin and takes_box(drawer) else {}
            rows = drawer(node(path), ob, opt.obstacle_opacity, **within)
            swatches += [r for r in rows or () if r not in swatches]
    surface = None
    if skin and opt.show_skin:
        surface = skin_surface(scene.skin, opt.skin_voxel)
        for name, row in draw_skin(vis["skin"], surface, opt.skin_opacity):
            paths.append(f"/meshcat/skin/{name}")
            swatches.append(row)
    planes = tuple(crop_plane(p, lo - opt.image_margin, hi + opt.image_margin) for p in opt.planes)
    for plane in planes:
        draw_plane(node(f"image/{plane.name}"), plane, opt.image_opacity)
        if opt.image_shown is not None and plane.name not in opt.image_shown:
            vis[f"image/{plane.name}"].set_property("visible", False)
    if scene is not None and opt.show_bounds:
        b0, b1 = scene.bounds_low, scene.bounds_high
        corners = np.array([[x, y, z] for x in (b0[0], b1[0]) for y in (b0[1], b1[1])
                            for z in (b0[2], b1[2])])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        seg = np.array([corners[e] for ab in edges for e in ab]).T * MM
        node("bounds").set_object(g.LineSegments(g.PointsGeometry(seg.astype(np.float32)),
                                                 g.LineBasicMaterial(color=0x8890a0)))
        if skin:  # the whole body: lines across the view
            vis["bounds"].set_property("visible", False)
    mark = max(1.2, 1.3 * radius)
    if not skin:  # a skin scene's insertion site is only the skin's reference point
        node("markers/insertion").set_object(g.Sphere(max(markers.insertion_tolerance, mark) * MM),
                                             g.MeshLambertMaterial(color=INSERTION_COLOUR))
        vis["markers/insertion"].set_transform(tf.translation_matrix(markers.insertion * MM))
    node("markers/target").set_object(g.Sphere(mark * 1.3 * MM), g.MeshLambertMaterial(color=TARGET_COLOUR))
    vis["markers/target"].set_transform(tf.translation_matrix(markers.target * MM))
    span = float(np.linalg.norm(insertion_axis(views, scene, markers)))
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
        if skin and (entry := entry_point(v)) is not None:
            draw_entry(node(f"entries/{key}"), *entry, v.colour)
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
    entries = [(v.caption or v.label, v.colour, f"peak f\u22a5 {v.peak.cost:.3g} mN/mm, L {v.length:.1f} mm, "
                f"n(0) {v.n[0]:.4g} mN" + (f"; {r}" if (r := risk_summary(v.plan)) else "")) for v in views]
    notes = ["tube: needle + clearance, coloured by its force", "collar: plan colour; bead: peak f\u22a5"]
    if any(p.startswith("/meshcat/entries/") for p in paths):
        notes.append("disc: where the plan enters the skin")
    if frames:
        notes.append("Open Controls > Animations > play: insertion")
    if len(swatches) > LEGEND_STRUCTURES:
        notes.append(f"... and {len(swatches) - LEGEND_STRUCTURES} more (Open Controls > obstacles)")
    if planes:
        lo_w, hi_w = planes[0].window
        hidden = [p.name for p in planes if opt.image_shown is not None and p.name not in opt.image_shown]
        seen = [p.name for p in planes if p.name not in hidden]
        what = f"{seen[0]} image slice at" if len(seen) == 1 else "image slices through"
        notes.append(f"{what} the target, grey {lo_w:g}..{hi_w:g}")
        if hidden:
            notes.append("other slices: Open Controls > Scene > meshcat > image")
    shown = swatches[:LEGEND_STRUCTURES]
    png, aspect = legend_png(entries, notes, swatches=shown)
    legend_h = 0.05 * HUD_DISTANCE * (2 * len(entries) + len(shown) + len(notes) + 0.5)
    _panel(node(f"{HUD}/legend"), png, aspect, legend_h,
           (-1.15 * HUD_DISTANCE + legend_h * aspect / 2, 0.72 * HUD_DISTANCE - legend_h / 2))
    if views:
        vis.window.send(_RawCommand(_switch_control(keys)))
    node(SENTINEL).set_object(g.Box([1e-6] * 3), g.MeshBasicMaterial(opacity=0.0, transparent=True))
    return BuiltScene(tuple(paths), centre, seconds, scales, (lo, hi), tuple(swatches), tuple(views),
                      planes, surface, tuple(entries))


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
