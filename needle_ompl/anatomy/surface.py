"""Closed triangle surfaces of voxel masks (marching cubes), in world millimetres."""

from __future__ import annotations

import numpy as np


def surface_mesh(mask: np.ndarray, affine: np.ndarray, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward-wound surface (vertices (n, 3) world mm, faces (m, 3)) of a boolean mask.

    Marching cubes at level 0.5 runs in index space on the mask cropped to its bounding box and
    padded with one free voxel (so surfaces at the image border close), every ``step`` voxels
    (1 for collision; coarser steps make lighter meshes for drawing; the far ends are padded
    further so that the last sample is a free voxel too: marching cubes drops a partial last
    cell, which would leave the surface open there), then the full affine maps the vertices to
    world mm. An affine with negative determinant reverses the winding, so the faces are
    flipped then; the enclosed volume is checked positive (outward normals).
    """
    import trimesh
    from skimage import measure

    hit = np.argwhere(mask)
    lo, hi = hit.min(axis=0), hit.max(axis=0) + 1
    extra = (-(hi - lo + 1)) % step  # then (padded size - 1) % step == 0
    box = np.pad(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], [(1, 1 + e) for e in extra]).astype(np.float32)
    verts, faces, _, _ = measure.marching_cubes(box, level=0.5, step_size=step)
    idx = verts + lo - 1.0
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    if np.linalg.det(affine[:3, :3]) < 0:
        faces = faces[:, ::-1]
    mesh = trimesh.Trimesh(world, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)
