"""Meshcat drawing of anatomy: segmentation structures in their colours, image slices.

:mod:`needle_ompl.viz.meshcat_scene` draws a
:class:`~needle_ompl.anatomy.obstacle.SegmentationObstacle` with :func:`draw_segmentation`
and image slices with :func:`draw_plane`; this module knows nothing of the scene builder.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np

from ..anatomy.obstacle import SegmentationObstacle
from .anatomy_colours import structure_colours
from .colours import Swatch, hex_colour
from .image_planes import Plane, plane_png
from .metres import MM
from .naming import unique_names

DISPLAY_VOXEL = 3.0
"""mm: segmentation surfaces are drawn by marching cubes every ~this many mm (>= 1 voxel)."""


def structure_node_names(names: Sequence[str]) -> list[str]:
    """Scene-tree names of structures: the name without ``/``, made unique (``name (2)``)."""
    return unique_names(name.replace("/", "-").strip() or "structure" for name in names)


def draw_segmentation(vis: Any, obstacle: SegmentationObstacle, opacity: float,
                      box: tuple[np.ndarray, np.ndarray] | None = None) -> list[Swatch]:
    """One child node per obstacle structure with voxels where the needle can be, each in its
    colour (:func:`needle_ompl.viz.anatomy_colours.structure_colours`); returns the legend rows.
    With ``box`` (low, high; mm) only the faces whose centroid lies in it are drawn (a
    skin-entry scene's needle can reach the whole body: the view shows the part around it).

    Only front faces are drawn (the surfaces are wound outward): the camera, framed on the
    corridor, often sits inside a large structure (a lung), which then does not veil the view.
    """
    colours = dict(zip(obstacle.structures, structure_colours(obstacle.structures), strict=True))
    names = dict(zip(obstacle.structures, structure_node_names([s.name for s in obstacle.structures]),
                     strict=True))
    step = max(1, int(round(DISPLAY_VOXEL / float(np.min(obstacle.segmentation.spacing)))))
    drawn: list[Swatch] = []
    for structure, mesh in obstacle.structure_meshes(step):
        colour = colours[structure]
        material = g.MeshLambertMaterial(color=hex_colour(colour), opacity=opacity, side=0,
                                         transparent=opacity < 1, depthWrite=opacity >= 1)
        verts, faces = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
        if box is not None:
            verts, faces = _within(verts, faces, *box)
            if not len(faces):
                continue
        mid = 0.5 * (verts.min(axis=0) + verts.max(axis=0))  # placed at its centre, so
        node = vis[names[structure]]                          # translucent sorting is sane
        node.set_object(g.TriangularMeshGeometry((verts - mid) * MM, faces.astype(np.uint32)), material)
        node.set_transform(tf.translation_matrix(mid * MM))
        drawn.append((structure.name, colour))
    return drawn


def _within(verts: np.ndarray, faces: np.ndarray, low: np.ndarray, high: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """The faces whose centroid lies in the box, with only the vertices they use."""
    centroid = verts[faces].mean(axis=1)
    faces = faces[np.all((centroid >= low) & (centroid <= high), axis=1)]
    used = np.unique(faces)
    return verts[used], np.searchsorted(used, faces)


class _TexturedMesh(g.TriangularMeshGeometry):
    """A triangle mesh with texture coordinates ``uv`` (N, 2) per vertex."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> None:
        super().__init__(vertices, faces)
        self.uv = np.asarray(uv, np.float32)

    def lower(self, object_data: Any) -> dict[str, Any]:
        out = super().lower(object_data)
        out["data"]["attributes"]["uv"] = g.pack_numpy_array(self.uv.T)
        return out


def draw_plane(vis: Any, plane: Plane, opacity: float = 1.0) -> None:
    """An image slice as a quad on its four corners (mm), its grey pixels as the texture,
    translucent when ``opacity`` < 1 (then it does not hide what lies behind it either).

    Corner order (:class:`~needle_ompl.viz.image_planes.Plane`) is pixel rows first, so pixel
    (0, 0) (the PNG's top-left, v = 1 as three.js flips textures) sits at corner 0.
    """
    uv = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 1.0], [1.0, 0.0]])
    mid = plane.corners.mean(axis=0)  # placed at its centre, so translucent sorting is sane
    geometry = _TexturedMesh((plane.corners - mid) * MM, np.array([[0, 1, 3], [0, 3, 2]]), uv)
    texture = g.ImageTexture(g.PngImage(plane_png(plane)))
    vis.set_object(geometry, g.MeshBasicMaterial(map=texture, side=2, opacity=opacity,
                                                 transparent=opacity < 1, depthWrite=opacity >= 1))
    vis.set_transform(tf.translation_matrix(mid * MM))
