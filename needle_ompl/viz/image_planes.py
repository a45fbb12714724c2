"""Grey-value images (CT, MR) for display: three orthogonal slices through a point.

:func:`read_image` reads a NIfTI (``.nii``, ``.nii.gz``) or NRRD (``.nrrd``, ``.nhdr``) image
of any numeric voxel type in the project's image world frame, RAS millimetres, through the
label-map import's readers (:mod:`needle_ompl.anatomy.label_map`): NIfTI's best affine; NRRD's
``space directions`` and ``space origin`` mapped by RAS = diag(-1, -1, 1) LPS (diag(-1, 1, 1)
for LAS). The affine takes a voxel *centre* index (i, j, k) to RAS mm.

:func:`orthogonal_planes` cuts the index planes i = i0, j = j0, k = k0 through the voxel
nearest a world point. Each :class:`Plane` is the whole slice: its four corners are the slice's
outer voxel corners (index -0.5 and n - 0.5 on the two in-plane axes) mapped through the
affine, so it has the image's own orientation (oblique or flipped grids included), and its
pixels are the slice's values put through a grey window (lo -> 0, hi -> 255).

:func:`crop_plane` keeps the part of a slice around a box (the viewer crops each slice to the
region it frames, so the slices do not wall off the view).

The default window is the CT window -1000..400 HU (:data:`CT_WINDOW`) when the image looks like
a CT (its smallest value <= -500, air), else its 1st..99th percentile.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..anatomy.label_map import nifti_proxy, read_nrrd
from ..errors import InputError

CT_WINDOW = (-1000.0, 400.0)
"""Grey window (HU) for CT: air black, soft tissue grey, bone white."""
PLANE_NAMES = ("sagittal", "coronal", "axial")
"""A plane is named by the RAS axis closest to its normal (x, y, z)."""


@dataclass(frozen=True, eq=False)
class Image:
    """Voxel values (I, J, K) and the 4x4 affine taking voxel-centre indices to RAS mm.

    ``data`` is an array or, for NIfTI, nibabel's array proxy (sliced on demand, scaled to
    the stored units): a CT is never held in memory as float64 for three slices."""

    data: Any
    affine: np.ndarray
    source: str = "image"

    def read(self, index: tuple[Any, ...], field: str = "--image") -> np.ndarray:
        """``data[index]`` as floats; a truncated or corrupt file raises InputError."""
        try:
            return np.asarray(self.data[index], float)
        except Exception as exc:  # nibabel / gzip / zlib raise many types for a broken stream
            raise InputError(f"{field} {self.source}", "data",
                             f"cannot read the voxels (truncated or corrupt?): {exc}") from None

    def world_to_index(self, point: np.ndarray) -> np.ndarray:
        """Continuous index (3,) of a world point (3,) mm."""
        inv = np.linalg.inv(self.affine)
        return inv[:3, :3] @ np.asarray(point, float) + inv[:3, 3]

    def index_to_world(self, index: np.ndarray) -> np.ndarray:
        """World points (m, 3) mm of continuous indices (m, 3)."""
        return np.asarray(index, float).reshape(-1, 3) @ self.affine[:3, :3].T + self.affine[:3, 3]


@dataclass(frozen=True, eq=False)
class Plane:
    """One slice: ``axis`` (0, 1, 2: the index held at ``index``), ``corners`` (4, 3) RAS mm
    and ``pixels`` (rows, cols) uint8, rows along the first in-plane index axis, columns along
    the second. ``corners`` are the outer corners of pixels (0, 0), (rows-1, 0), (0, cols-1)
    and (rows-1, cols-1), in that order; ``window`` the grey window the pixels went through."""

    name: str
    axis: int
    index: int
    corners: np.ndarray
    pixels: np.ndarray
    window: tuple[float, float] = CT_WINDOW


def read_image(path: str | Path, field: str = "--image") -> Image:
    """A 3-D NIfTI or NRRD image in RAS mm; any problem raises InputError naming ``field``."""
    p = Path(path)
    source = f"{field} {p}"
    if p.is_dir():
        raise InputError(source, "", "is a folder: give a NIfTI or NRRD image file")
    if not p.is_file():
        raise InputError(source, "", "no such file")
    name = p.name.lower()
    if name.endswith((".nii", ".nii.gz")):
        data, affine = nifti_proxy(str(p), source)  # sliced on demand: three planes, not the CT
    elif name.endswith((".nrrd", ".nhdr")):
        data, affine = read_nrrd(str(p), source)
    else:
        raise InputError(source, "", "unknown image format (expected .nii, .nii.gz, .nrrd or .nhdr)")
    shape = tuple(data.shape)
    if len(shape) == 4 and shape[3] == 1:
        data, shape = Image(data, affine, str(p)).read((Ellipsis, 0), field), shape[:3]
    if len(shape) != 3 or min(shape) < 1:
        raise InputError(source, "data", f"expected a 3-D image, got shape {shape}")
    if data.dtype.kind not in "iufb":
        raise InputError(source, "data", f"unsupported voxel type {data.dtype}")
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(source, "affine", "voxel-to-world transform is singular or not finite")
    return Image(data, affine, str(p))


def default_window(image: Image) -> tuple[float, float]:
    """:data:`CT_WINDOW` for a CT (smallest value <= -500), else the 1st..99th percentile
    (of at most ~2 million voxels, every n-th along each axis)."""
    step = max(1, int(np.ceil((np.prod(image.data.shape) / 2e6) ** (1 / 3))))
    data = image.read((slice(None, None, step),) * 3)
    finite = data[np.isfinite(data)]
    if finite.size == 0:
        return 0.0, 1.0
    if float(finite.min()) <= -500.0:
        return CT_WINDOW
    lo, hi = (float(v) for v in np.percentile(finite, [1.0, 99.0]))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def window_pixels(values: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """Values -> uint8 grey: ``window[0]`` and below 0, ``window[1]`` and above 255, NaN 0."""
    lo, hi = window
    t = (np.asarray(values, float) - lo) / max(hi - lo, 1e-12)
    return np.rint(255 * np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)).astype(np.uint8)


def orthogonal_planes(image: Image, point: np.ndarray, window: tuple[float, float] | None = None,
                      field: str = "--image") -> list[Plane]:
    """The slices i = i0, j = j0, k = k0 through the voxel nearest ``point`` (mm).

    A point outside the grid raises InputError (the image does not show the scene there).
    """
    idx = np.rint(image.world_to_index(point)).astype(int)
    shape = np.array(image.data.shape)
    if np.any(idx < 0) or np.any(idx >= shape):
        p = ", ".join(f"{v:.1f}" for v in np.asarray(point, float))
        raise InputError(f"{field} {image.source}", "", f"the target ({p}) mm lies outside the image "
                         "(is it the scene's image, in the same patient frame?)")
    win = default_window(image) if window is None else window
    planes: list[Plane] = []
    for axis in range(3):
        a, b = (k for k in range(3) if k != axis)
        cut: list[slice | int] = [slice(None)] * 3
        cut[axis] = int(idx[axis])
        pixels = window_pixels(image.read(tuple(cut), field), win)
        lo_a, hi_a, lo_b, hi_b = -0.5, shape[a] - 0.5, -0.5, shape[b] - 0.5
        corners = np.full((4, 3), float(idx[axis]))
        corners[:, a] = (lo_a, hi_a, lo_a, hi_a)
        corners[:, b] = (lo_b, lo_b, hi_b, hi_b)
        normal = np.cross(image.affine[:3, a], image.affine[:3, b])
        name = PLANE_NAMES[int(np.argmax(np.abs(normal)))]
        if any(p.name == name for p in planes):  # an oblique grid: two slices near one axis
            name = f"{name} ({'ijk'[axis]})"
        planes.append(Plane(name, axis, int(idx[axis]), image.index_to_world(corners), pixels, win))
    return planes


EDGE = 1e-6
"""Pixels: a box edge this close to a pixel edge counts as on it (round-off of the projection)."""


def crop_plane(plane: Plane, low: np.ndarray, high: np.ndarray) -> Plane:
    """The pixels of ``plane`` covering the box ``low``..``high`` (mm) seen along the plane's
    normal: the box's eight corners are projected onto the plane (coordinates u, v in 0..1
    along the edges corner 0 -> 1 and corner 0 -> 2), and the rows and columns of pixels the
    projections' range touches are kept (at least one of each); corners are those pixels'
    outer corners, in the same order."""
    c0 = plane.corners[0]
    edges = np.column_stack([plane.corners[1] - c0, plane.corners[2] - c0])  # (3, 2)
    box = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                    for z in (low[2], high[2])], float)
    uv = np.linalg.lstsq(edges, (box - c0).T, rcond=None)[0]  # (2, 8)
    rows, cols = plane.pixels.shape
    cut = []
    for coord, n in ((uv[0], rows), (uv[1], cols)):
        start = int(np.clip(np.floor(coord.min() * n + EDGE), 0, n - 1))  # a box edge on a pixel
        stop = int(np.clip(np.ceil(coord.max() * n - EDGE), start + 1, n))  # edge takes no more
        cut.append((start, stop))
    (r0, r1), (k0, k1) = cut
    pixel_corners = ((r0, k0), (r1, k0), (r0, k1), (r1, k1))
    corners = np.array([c0 + edges @ [r / rows, k / cols] for r, k in pixel_corners])
    return Plane(plane.name, plane.axis, plane.index, corners, plane.pixels[r0:r1, k0:k1], plane.window)


def plane_png(plane: Plane) -> bytes:
    """The plane's pixels as a grey PNG (row 0 at the top)."""
    import io

    from PIL import Image as PILImage

    buf = io.BytesIO()
    PILImage.fromarray(np.ascontiguousarray(plane.pixels), "L").save(buf, format="PNG")
    return buf.getvalue()
