"""What the viewer's first view frames: the content box (mm) and the camera looking at it.

:func:`content_box` holds the plans, the target (and its direction arrow) and the insertion
site, plus, within the planning workspace, the obstacles. A scene with anatomy (a segmentation
obstacle, or entry through the skin: a whole CT is far larger than the needle's corridor)
frames only the corridor, grown by :data:`CORRIDOR_MARGIN`; a skin-entry scene's insertion
site is only the skin's reference point, so with plans shown it frames the plans (which start
on the skin) and the target. :func:`place_camera` looks at the box's centre from the side of
the insertion axis, optionally raised and turned toward outside the body at the entry.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..anatomy.obstacle import SegmentationObstacle
from .colours import Markers, PlanView
from .metres import MM
from .shapes import obstacle_shape

CORRIDOR_MARGIN = 15.0
"""mm around plans and markers framed by the camera in scenes with anatomy."""
OUTSIDE_TILT = 0.6
"""Weight of the outward direction against the unit side direction (1: 45 degrees out)."""
SKIN_DISTANCE = 1.2
"""How much farther the camera stands in a skin-entry scene than where the box fills the view,
so the body's outline shows around the corridor."""


def is_skin_scene(scene: Any) -> bool:
    """The scene's needle enters anywhere on the skin (``scene.skin``)."""
    return getattr(scene, "skin", None) is not None


def content_box(views: Sequence[PlanView], scene: Any, markers: Markers) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners (mm) of what the first view shows (module docstring)."""
    skin = is_skin_scene(scene)
    ends = [markers.target[None]] if skin and views else [markers.insertion[None], markers.target[None]]
    pts = [v.points for v in views] + ends
    if markers.target_direction is not None:
        start = views[0].points[0] if skin and views else markers.insertion
        span = float(np.linalg.norm(markers.target - start))
        d = markers.target_direction
        pts.append((markers.target + 0.12 * span * d / np.linalg.norm(d))[None])
    obstacles = scene.obstacles if scene is not None else ()
    if skin or any(isinstance(ob, SegmentationObstacle) for ob in obstacles):  # anatomy: the corridor
        allp = np.vstack(pts)
        return allp.min(axis=0) - CORRIDOR_MARGIN, allp.max(axis=0) + CORRIDOR_MARGIN
    for ob in obstacles:
        shape = obstacle_shape(ob)
        if shape is not None:  # framed within the planning workspace
            pts.append(np.clip(shape.extent(), scene.bounds_low, scene.bounds_high))
    allp = np.vstack(pts)
    return allp.min(axis=0), allp.max(axis=0)


def insertion_axis(views: Sequence[PlanView], scene: Any, markers: Markers) -> np.ndarray:
    """Insertion site -> target; in a skin-entry scene the first plan's entry -> target."""
    start = views[0].points[0] if is_skin_scene(scene) and views else markers.insertion
    return markers.target - start


def outward(views: Sequence[PlanView]) -> np.ndarray | None:
    """The mean outward skin normal at the plans' recorded entries (unit), or None."""
    normals = [-np.asarray(n, float) for v in views
               if isinstance(e := v.plan.get("entry"), dict) and (n := e.get("normal")) is not None]
    mean = np.sum(normals, axis=0) if normals else None
    return None if mean is None or np.linalg.norm(mean) < 1e-9 else mean / np.linalg.norm(mean)


def place_camera(vis: Any, lo: np.ndarray, hi: np.ndarray, axis: np.ndarray,
                 outside: np.ndarray | None = None, rise: float = 0.35, distance: float = 1.0) -> None:
    """Look at the centre (the origin after centring) from the side of the insertion axis,
    raised by ``rise`` (the up component against the unit side: 0.35 about 19 degrees, 1
    45 degrees), from ``distance`` times where the box just fills the view. With ``outside``
    (a unit vector out of the body at the entry: the outward skin normal) the camera turns
    toward it by :data:`OUTSIDE_TILT`, so the plans run into the view from their entry rather
    than across it, and the entries face the camera."""
    a = axis / max(np.linalg.norm(axis), 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    side = np.array([0.66, -0.75, 0.0]) if abs(a[2]) > 0.7 else np.cross(a, up)
    side = side - np.dot(side, a) * a
    direction = side / np.linalg.norm(side) + rise * up
    if outside is not None:
        direction = direction + OUTSIDE_TILT * np.asarray(outside, float)
    direction /= np.linalg.norm(direction)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) * MM
    x, y, z = direction * max(radius, 1e-3) / np.sin(np.radians(37.5)) * 0.98 * distance
    vis["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])
