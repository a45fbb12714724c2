"""Meshcat drawing of a skin-entry scene's body surface and of where each plan enters.

A scene whose needle may enter anywhere on the skin (``scene.skin``, a
:class:`needle_ompl.regions.skin.SkinRegion`) is drawn with its body surface, light and mostly
transparent, in two switchable nodes under ``skin/``::

    skin/surface        the body surface (away from the entry area, when that is drawn)
    skin/entry_area     the admissible skin (within the needle's reach and ``within``, clear
                        of obstacles), tinted, when it is a patch: at most
                        :data:`ENTRY_AREA_MAX_FRACTION` of the surface (a tint over nearly
                        all the skin would say nothing)

:func:`skin_surface` makes that surface: marching cubes of the body mask
(``skin.body.mask``: the body within the needle's reach) every ~:data:`SKIN_VOXEL` mm
(:func:`needle_ompl.anatomy.surface.surface_mesh`), open where the image or the reach cuts the
body (the border slices are replicated outward before marching cubes and every face reaching
beyond the mask's outer voxel faces is dropped: there the body goes on, it is not skin). A face belongs to
the entry area when its centroid lies within one display voxel of an admissible entry point
(``skin.points``). Both sides are drawn, so from outside the body its near wall is a light
veil and its far wall a backdrop that outlines the body behind the anatomy.

:func:`draw_entry` marks where a plan enters: a flat disc on the skin, across the inward
normal, in the plan's identity colour. Lengths in mm; this module knows nothing of the scene
builder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np

from ..anatomy.surface import surface_mesh
from .colours import Swatch, hex_colour
from .metres import MM

SKIN_VOXEL = 6.0
"""mm: the skin is drawn by marching cubes every ~this many mm (>= 1 voxel): light pages."""
SKIN_COLOUR = (205, 140, 110)
ENTRY_AREA_COLOUR = (150, 200, 120)
SKIN_OPACITY = 0.12
ENTRY_AREA_OPACITY = 0.2
SKIN_NAME = "skin (body surface)"
ENTRY_AREA_NAME = "admissible entry skin"
ENTRY_AREA_MAX_FRACTION = 0.5
ENTRY_DISC_RADIUS = 3.0
"""mm: radius of the disc marking a plan's entry point."""


@dataclass(frozen=True, eq=False)
class SkinSurface:
    """The drawn skin: ``vertices`` (n, 3) mm, ``faces`` (m, 3), ``admissible`` (m,) bool
    (the face lies on the admissible skin) and the marching-cubes ``step`` (voxels)."""

    vertices: np.ndarray
    faces: np.ndarray
    admissible: np.ndarray
    step: int


def skin_surface(skin: Any, voxel: float = SKIN_VOXEL) -> SkinSurface:
    """The body surface of ``skin`` (a SkinRegion) every ~``voxel`` mm (module docstring)."""
    from scipy.spatial import cKDTree

    body, affine = skin.body.mask, np.asarray(skin.body.affine, float)
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    step = max(1, int(round(voxel / float(spacing.min()))))
    pad = 2 * step
    shifted = affine @ tf.translation_matrix([-pad] * 3)  # index 0 of the padded mask
    verts, faces = surface_mesh(np.pad(np.asarray(body, bool), pad, mode="edge"), shifted, step)
    inv = np.linalg.inv(affine)
    idx = verts @ inv[:3, :3].T + inv[:3, 3]
    within = np.all((idx >= -0.5 - 1e-6) & (idx <= np.array(body.shape) - 0.5 + 1e-6), axis=1)
    faces = faces[np.all(within[faces], axis=1)]
    used = np.unique(faces)
    renumber = np.full(len(verts), -1, np.int64)
    renumber[used] = np.arange(used.size)
    verts, faces = verts[used], renumber[faces]
    reach = step * float(spacing.max())
    gap, _ = cKDTree(skin.points).query(verts[faces].mean(axis=1), distance_upper_bound=reach)
    return SkinSurface(verts, faces, np.isfinite(gap), step)


def _part(vis: Any, verts: np.ndarray, faces: np.ndarray, colour: tuple[int, int, int],
          opacity: float) -> None:
    """The faces' own vertices as one two-sided translucent mesh placed at its centre."""
    used = np.unique(faces)
    local = np.searchsorted(used, faces).astype(np.uint32)
    pts = verts[used]
    mid = 0.5 * (pts.min(axis=0) + pts.max(axis=0))  # translucent objects sort by position
    material = g.MeshLambertMaterial(color=hex_colour(colour), opacity=opacity, transparent=True,
                                     depthWrite=False, side=2)
    vis.set_object(g.TriangularMeshGeometry(((pts - mid) * MM).astype(np.float32), local), material)
    vis.set_transform(tf.translation_matrix(mid * MM))


def draw_skin(vis: Any, surface: SkinSurface, opacity: float = SKIN_OPACITY) -> list[tuple[str, Swatch]]:
    """``surface`` at ``vis`` as its children ``surface`` and ``entry_area`` (either left out
    when it has no face); returns (child name, legend row) of each drawn. ``opacity`` is the
    surface's (the entry area is a little more opaque)."""
    rows: list[tuple[str, Swatch]] = []
    patch = surface.admissible if surface.admissible.mean() <= ENTRY_AREA_MAX_FRACTION else \
        np.zeros(len(surface.faces), bool)
    parts = ((surface.faces[~patch], "surface", SKIN_COLOUR, opacity, SKIN_NAME),
             (surface.faces[patch], "entry_area", ENTRY_AREA_COLOUR,
              opacity * ENTRY_AREA_OPACITY / SKIN_OPACITY, ENTRY_AREA_NAME))
    for faces, name, colour, alpha, label in parts:
        if len(faces):
            _part(vis[name], surface.vertices, faces, colour, min(1.0, alpha))
            rows.append((name, (label, colour)))
    return rows


def draw_entry(vis: Any, point: np.ndarray, normal: np.ndarray | None, colour: tuple[int, int, int],
               radius: float = ENTRY_DISC_RADIUS) -> None:
    """A disc of ``radius`` mm lying on the skin at ``point`` across the inward ``normal``
    (a ball when the plan records no normal), in ``colour``."""
    material = g.MeshLambertMaterial(color=hex_colour(colour))
    p = np.asarray(point, float)
    if normal is None or not np.all(np.isfinite(normal)) or np.linalg.norm(normal) < 1e-12:
        vis.set_object(g.Sphere(0.5 * radius * MM), material)
        vis.set_transform(tf.translation_matrix(p * MM))
        return
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    thickness = 0.15 * radius
    y = np.array([0.0, 1.0, 0.0])  # three.js cylinders stand along +y: turn +y onto n
    w = np.cross(y, n)
    angle = float(np.arctan2(np.linalg.norm(w), float(y @ n)))
    axis = w if np.linalg.norm(w) > 1e-12 else np.array([1.0, 0.0, 0.0])
    T = tf.translation_matrix((p - 0.5 * thickness * n) * MM) @ tf.rotation_matrix(angle, axis)
    vis.set_object(g.Cylinder(thickness * MM, radius * MM), material)
    vis.set_transform(T)
