"""The needle of a plan as a closed surface model for 3D Slicer: legacy VTK or ASCII STL.

The tube has radius r = needle diameter / 2 around the centreline polyline (the plan's
points), ``sides`` vertices per ring, one ring per point, and a flat cap (a fan around the
end point) at the base and at the tip; it is closed (every edge shared by two triangles) and
wound outward (counter-clockwise seen from outside). Ring j sits in the plane bisecting the
two polyline segments that meet at its point (the plane normal to the segment at the ends),
with a parallel-transported frame (no twist), and every ring vertex lies at distance exactly
r from the polyline: a vertex in direction e from point p_i gets distance

    rho = r / sqrt(1 - (e . d_i)^2)  if e . d_i > 0 (inner side of the bend, on the miter of
                                      the two segment cylinders),    rho = r  otherwise,

with d_i the direction of the segment leaving p_i (e . d_(i-1) = -e . d_i in that plane).
Consecutive duplicate points are dropped first; a bend of 90 degrees or more between two
segments is rejected (no tube can follow it).

Slicer decides the coordinate system of a model file from its header: vtkMRMLModelStorageNode
looks for ``SPACE=RAS`` or ``SPACE=LPS`` in the VTK header line (vtkPolyDataReader::GetHeader)
and in the STL header (the text after ``solid`` of an ASCII STL); without one it assumes LPS
and warns. The vertices are written in that system. VTK files carry the point-data scalar
``f_perp`` (mN/mm, per ring the value at its centreline point) for colouring by force; STL
cannot carry scalars. STL is written as ASCII through trimesh, with full precision (a binary
STL stores float32, about 1e-5 mm at 100 mm from the origin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .centreline import PlanCentreline
from .frames import from_world

SIDES = 12
"""Vertices per ring."""
SUFFIXES: tuple[str, ...] = (".vtk", ".stl")
_DUPLICATE = 1e-9
"""mm: consecutive centreline points closer than this are one point of the tube."""


@dataclass(frozen=True, eq=False)
class TubeMesh:
    """Triangle surface: ``vertices`` (V, 3) float64 mm, ``faces`` (F, 3) int, and per vertex
    the index of the centreline point it belongs to (``point``, (V,); cap centres included)."""

    vertices: np.ndarray
    faces: np.ndarray
    point: np.ndarray


def tube_mesh(points: np.ndarray, radius: float, sides: int = SIDES, source: str = "points") -> TubeMesh:
    """The closed, outward-wound tube of ``radius`` around the polyline ``points`` (N, 3)."""
    p_all = np.asarray(points, float)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p_all, axis=0), axis=1) > _DUPLICATE])
    index = np.flatnonzero(keep)
    p = p_all[index]
    if len(p) < 2 or not radius > 0 or sides < 3:
        raise ValueError("a tube needs two distinct points, a positive radius and three sides")
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    turn = np.einsum("ij,ij->i", d[:-1], d[1:])
    if turn.size and turn.min() <= 0.0:
        i = int(index[1 + int(np.argmin(turn))])
        raise InputError(source, f"points[{i}]", "the centreline turns by 90 degrees or more here")
    t = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    u = np.empty_like(p)
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u[0] = ref - np.dot(ref, t[0]) * t[0]
    u[0] /= np.linalg.norm(u[0])
    for i in range(1, len(p)):
        v = u[i - 1] - np.dot(u[i - 1], t[i]) * t[i]
        u[i] = v / np.linalg.norm(v)
    w = np.cross(t, u)
    ang = 2.0 * np.pi * np.arange(sides) / sides
    e = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * w[:, None, :]
    ahead = np.einsum("ijk,ik->ij", e, np.vstack([d, np.zeros((1, 3))]))
    ahead[0] = ahead[-1] = 0.0
    rho = radius / np.sqrt(1.0 - np.clip(ahead, 0.0, None) ** 2)
    rings = (p[:, None, :] + rho[..., None] * e).reshape(-1, 3)
    n = len(p)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(sides), indexing="ij")
    a, b = i * sides + j, i * sides + (j + 1) % sides
    side = np.concatenate([np.stack([a, b, a + sides], -1), np.stack([b, b + sides, a + sides], -1)])
    base, tip = n * sides, n * sides + 1
    k = np.arange(sides)
    caps = [np.stack([np.full(sides, base), (k + 1) % sides, k], -1),
            np.stack([np.full(sides, tip), (n - 1) * sides + k, (n - 1) * sides + (k + 1) % sides], -1)]
    faces = np.concatenate([side.reshape(-1, 3), *caps]).astype(np.int64)
    vertices = np.vstack([rings, p[0], p[-1]])
    point = np.concatenate([np.repeat(index, sides), index[[0, -1]]])
    return TubeMesh(vertices, faces, point)


def model_text(plan: PlanCentreline, system: str, suffix: str, sides: int = SIDES) -> str:
    """The model file of ``plan`` (suffix ``.vtk`` or ``.stl``) with vertices in ``system``."""
    mesh = tube_mesh(plan.points, plan.needle_radius(), sides, plan.source)
    mesh = TubeMesh(from_world(mesh.vertices, system), mesh.faces, mesh.point)
    title = f"needle-ompl {plan.label[:40]} needle (mm) SPACE={system}"
    if suffix.lower() == ".vtk":
        return vtk_text(mesh, plan.f_perp[mesh.point], title)
    if suffix.lower() == ".stl":
        return stl_text(mesh, title)
    raise ValueError(f"unknown model suffix {suffix!r}")


def vtk_text(mesh: TubeMesh, f_perp: np.ndarray, title: str) -> str:
    """Legacy VTK POLYDATA (ASCII, version 4.2 as Slicer writes) with point scalar ``f_perp``.

    ``title`` is the header line (at most 255 characters, one line) and carries ``SPACE=``.
    """
    if "\n" in title or len(title) > 255:
        raise ValueError("a VTK header is one line of at most 255 characters")
    lines = ["# vtk DataFile Version 4.2", title, "ASCII", "DATASET POLYDATA",
             f"POINTS {len(mesh.vertices)} double"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in mesh.vertices.tolist()]
    lines.append(f"POLYGONS {len(mesh.faces)} {4 * len(mesh.faces)}")
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces.tolist()]
    lines += [f"POINT_DATA {len(mesh.vertices)}", "SCALARS f_perp double 1", "LOOKUP_TABLE default"]
    lines += [repr(float(v)) for v in f_perp]
    return "\n".join(lines) + "\n"


def stl_text(mesh: TubeMesh, title: str) -> str:
    """ASCII STL through trimesh; ``title`` (at most 80 characters) follows ``solid``."""
    import trimesh

    surface = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    surface.metadata["name"] = title
    if len(title) > 80 or "\n" in title:
        raise ValueError("an STL solid name is one line of at most 80 characters")
    return trimesh.exchange.stl.export_stl_ascii(surface)
