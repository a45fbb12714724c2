"""Meshcat drawing of obstacles: from their shape, or by the drawer registered for their type.

Segmentations are drawn by the anatomy drawer
(:func:`needle_ompl.viz.meshcat_anatomy.draw_segmentation`); other packages may register
drawers of their own types (:func:`register_obstacle_drawer`). Anything else is drawn from the
shape :func:`needle_ompl.viz.shapes.obstacle_shape` finds (a ball or a triangle mesh, mm) in
:data:`OBSTACLE_COLOUR`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any

import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np

from ..anatomy.obstacle import SegmentationObstacle
from .colours import Swatch
from .meshcat_anatomy import draw_segmentation
from .metres import MM
from .shapes import Ball, Shape, obstacle_shape

OBSTACLE_COLOUR = 0xb8b0a8

ObstacleDrawer = Callable[[Any, Any, float], Sequence[Swatch] | None]
"""drawer(vis, obstacle, opacity): draw one obstacle (mm) at the node ``vis``; it may return
legend rows (name, RGB 0-255) for what it drew in its own colours. A drawer with a ``box``
keyword is given, in a skin-entry scene, the box (low, high; mm) to draw within."""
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


def takes_box(drawer: ObstacleDrawer) -> bool:
    """The drawer takes the ``box`` keyword."""
    try:
        return "box" in inspect.signature(drawer).parameters
    except (TypeError, ValueError):  # a builtin or a C callable
        return False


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
