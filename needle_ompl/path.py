"""NeedlePath: a start frame plus constant-curvature segments, base -> tip; JSON files.

Path file (``format: needle-ompl/path``, version 1; plan files are read the same way)::

    {"format": "needle-ompl/path", "version": 1,
     "start": {"position": [x, y, z], "direction": [dx, dy, dz],
               "rotation": [[...], [...], [...]]},          # optional, see below
     "segments": [{"length": mm, "curvature": 1/mm, "bend_angle": rad}, ...]}

``start`` is optional (default: origin, insertion along +z, bend reference +x). It may give
``rotation`` (3x3, columns = frame x, y, z axes), or ``direction`` (z axis) with an optional
``x_axis``. Segments run base to tip; ``bend_angle`` is measured in the frame at the start of
the segment (see :mod:`needle_ompl.geometry`).

Heterogeneous tissue: a segment may carry the tissue it lies in as ``mu`` (both rotation
states) or ``mu_rot`` and ``mu_norot``, with ``f_c``; then every segment must, and the force
model's constants are replaced segment by segment (plans in segmented anatomy do this).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .force import Tissue
from .geometry import arc_apply, arc_points, frame_from_direction
from .validate import mapping, number, read_text, require, vector

PATH_FORMAT = "needle-ompl/path"
PLAN_FORMAT = "needle-ompl/plan"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Centreline:
    """Samples of a path: arc length s (mm), points and unit tangents (m, 3), segment index."""

    s: np.ndarray
    points: np.ndarray
    tangents: np.ndarray
    segment: np.ndarray


@dataclass(frozen=True, eq=False)
class NeedlePath:
    """Start frame (position mm, rotation columns x, y, z) and segments base -> tip."""

    curvature: np.ndarray
    bend_angle: np.ndarray
    length: np.ndarray
    start_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    tissue: Tissue | None = None
    """Per-segment (mu_rot, mu_norot, f_c), or None for the force model's uniform tissue."""

    def __post_init__(self) -> None:
        for name in ("curvature", "bend_angle", "length", "start_position", "start_rotation"):
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=float))
        t = self.tissue
        if t is not None and not (t.mu_rot.shape == t.mu_norot.shape == t.f_c.shape == self.length.shape):
            raise ValueError("tissue needs one (mu_rot, mu_norot, f_c) per segment")

    @property
    def n_segments(self) -> int:
        return int(self.length.size)

    @property
    def total_length(self) -> float:
        """Insertion length L (mm)."""
        return float(self.length.sum())

    @property
    def boundaries(self) -> np.ndarray:
        """Arc lengths s_0 = 0, s_1, ..., s_S = L of the segment joins."""
        return np.concatenate([[0.0], np.cumsum(self.length)])

    def frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The frame at every segment boundary, base first, tip last."""
        out = [(self.start_position, self.start_rotation)]
        p, R = out[0]
        for k, phi, ell in zip(self.curvature, self.bend_angle, self.length, strict=True):
            p, R = arc_apply(p, R, float(k), float(phi), float(ell))
            out.append((p, R))
        return out

    def end_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The tip frame (position, rotation) at the end of insertion."""
        return self.frames()[-1]

    def sample(self, spacing: float = 0.5) -> Centreline:
        """Centreline at arc-length steps of at most ``spacing`` (mm), joins included."""
        if not spacing > 0:
            raise ValueError("spacing must be positive")
        frames = self.frames()
        s_all, pts, tans, segs = [], [], [], []
        base = 0.0
        for i, (k, phi, ell) in enumerate(zip(self.curvature, self.bend_angle, self.length,
                                               strict=True)):
            count = max(1, int(math.ceil(ell / spacing)))
            u = np.linspace(0.0, ell, count + 1)[:-1] if i < self.n_segments - 1 else \
                np.linspace(0.0, ell, count + 1)
            p, R = frames[i]
            P, T = arc_points(p, R, float(k), float(phi), u)
            s_all.append(base + u)
            pts.append(P)
            tans.append(T)
            segs.append(np.full(u.size, i))
            base += float(ell)
        if not s_all:
            p, R = frames[0]
            return Centreline(np.zeros(1), p[None, :], R[:, 2][None, :], np.zeros(1, int))
        return Centreline(np.concatenate(s_all), np.vstack(pts), np.vstack(tans),
                          np.concatenate(segs))

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """Centreline points (m, 3) at arc lengths ``s`` (m,) from the base, clipped to [0, L]."""
        s = np.clip(np.asarray(s, float).reshape(-1), 0.0, self.total_length)
        if self.n_segments == 0:
            return np.repeat(self.start_position[None, :], s.size, axis=0)
        bounds = self.boundaries
        seg = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, self.n_segments - 1)
        out = np.empty((s.size, 3))
        for i, (p, R) in enumerate(self.frames()[:-1]):
            m = seg == i
            if m.any():
                out[m] = arc_points(p, R, float(self.curvature[i]), float(self.bend_angle[i]),
                                    s[m] - bounds[i])[0]
        return out

    def reversed_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(curvature, bend_angle, length) tip -> base, as a backward search builds them."""
        return self.curvature[::-1], self.bend_angle[::-1], self.length[::-1]

    def to_dict(self) -> dict[str, Any]:
        """The path-file form."""
        return {
            "format": PATH_FORMAT,
            "version": FORMAT_VERSION,
            "start": {
                "position": self.start_position.tolist(),
                "direction": self.start_rotation[:, 2].tolist(),
                "rotation": self.start_rotation.tolist(),
            },
            "segments": [self._segment(i) for i in range(self.n_segments)],
        }

    def _segment(self, i: int) -> dict[str, float]:
        out = {"length": float(self.length[i]), "curvature": float(self.curvature[i]),
               "bend_angle": float(self.bend_angle[i])}
        if self.tissue is not None:
            out.update(mu_rot=float(self.tissue.mu_rot[i]), mu_norot=float(self.tissue.mu_norot[i]),
                       f_c=float(self.tissue.f_c[i]))
        return out


def from_dict(obj: Any, source: str, kappa_max: float | None = None) -> NeedlePath:
    """Parse a path (or plan) object; reject bad fields by name.

    Lengths must be >= 0 and curvatures in [0, kappa_max] (when ``kappa_max`` is given).
    """
    obj = mapping(source, "", obj)
    fmt = obj.get("format")
    if fmt is not None and fmt not in (PATH_FORMAT, PLAN_FORMAT):
        raise InputError(source, "format", f"expected {PATH_FORMAT!r} or {PLAN_FORMAT!r}, got {fmt!r}")
    version = obj.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise InputError(source, "version", f"unsupported version {version!r} (expected 1)")
    segments = require(source, obj, "segments")
    if not isinstance(segments, list) or not segments:
        raise InputError(source, "segments", "expected a non-empty list of segments")
    kap, phi, ell, tissue = [], [], [], []
    for i, seg in enumerate(segments):
        pre = f"segments[{i}]."
        seg = mapping(source, f"segments[{i}]", seg)
        ell.append(number(source, pre + "length", require(source, seg, "length", pre), minimum=0.0))
        kap.append(number(source, pre + "curvature", require(source, seg, "curvature", pre),
                          minimum=0.0, maximum=None if kappa_max is None else kappa_max * (1 + 1e-9)))
        phi.append(number(source, pre + "bend_angle", seg.get("bend_angle", 0.0)))
        tissue.append(_segment_tissue(source, pre, seg))
    if not sum(ell) > 0.0:
        raise InputError(source, "segments", "total length must be positive")
    given = [t is not None for t in tissue]
    if any(given) and not all(given):
        i = given.index(False)
        raise InputError(source, f"segments[{i}].f_c",
                         "tissue (mu, f_c) given for some segments but not this one")
    tis = Tissue(*(np.array(col) for col in zip(*tissue, strict=True))) if all(given) else None
    position, rotation = _start_frame(obj.get("start", obj.get("start_frame")), source)
    return NeedlePath(np.array(kap), np.array(phi), np.array(ell), position, rotation, tis)


def _segment_tissue(source: str, pre: str, seg: Mapping[str, Any]) -> tuple[float, float, float] | None:
    """(mu_rot, mu_norot, f_c) of a segment that names its tissue, else None."""
    keys = {"mu", "mu_rot", "mu_norot", "f_c"} & set(seg)
    if not keys:
        return None
    if "mu" in seg and ("mu_rot" in seg or "mu_norot" in seg):
        raise InputError(source, pre + "mu", "give mu or mu_rot and mu_norot, not both")
    if "mu" in seg:
        mu_r = mu_n = number(source, pre + "mu", seg["mu"], minimum=0.0)
    else:
        mu_r = number(source, pre + "mu_rot", require(source, seg, "mu_rot", pre), minimum=0.0)
        mu_n = number(source, pre + "mu_norot", require(source, seg, "mu_norot", pre), minimum=0.0)
    return mu_r, mu_n, number(source, pre + "f_c", require(source, seg, "f_c", pre), minimum=0.0)


def _start_frame(obj: Any, source: str) -> tuple[np.ndarray, np.ndarray]:
    if obj is None:
        return np.zeros(3), np.eye(3)
    obj = mapping(source, "start", obj)
    position = vector(source, "start.position", obj.get("position", [0.0, 0.0, 0.0]))
    if "rotation" in obj:
        rot = obj["rotation"]
        if not isinstance(rot, list) or len(rot) != 3:
            raise InputError(source, "start.rotation", "expected a 3x3 matrix")
        R = np.array([vector(source, f"start.rotation[{i}]", row) for i, row in enumerate(rot)])
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError(source, "start.rotation", "not a rotation matrix")
        if "direction" in obj:
            d = vector(source, "start.direction", obj["direction"], nonzero=True)
            if np.dot(d / np.linalg.norm(d), R[:, 2]) < 1 - 1e-6:
                raise InputError(source, "start.direction", "disagrees with start.rotation")
        return position, R
    d = vector(source, "start.direction", obj.get("direction", [0.0, 0.0, 1.0]), nonzero=True)
    x = obj.get("x_axis")
    hint = None if x is None else vector(source, "start.x_axis", x, nonzero=True)
    try:
        return position, frame_from_direction(d, hint)
    except ValueError:
        raise InputError(source, "start.x_axis", "parallel to start.direction") from None


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; missing, unreadable or malformed files name the file."""
    path = Path(path)
    text = read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(str(path), "", f"not valid JSON ({exc.msg} at line {exc.lineno})") from None


def load(path: str | Path, kappa_max: float | None = None) -> NeedlePath:
    """Read a path or plan file."""
    return from_dict(read_json(path), str(path), kappa_max)


def write_json_atomic(path: str | Path, obj: Mapping[str, Any] | list) -> None:
    """Write JSON through a temporary file and rename, so no reader sees a partial file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    tmp.replace(path)


def save(path: str | Path, needle_path: NeedlePath) -> None:
    write_json_atomic(path, needle_path.to_dict())


def check_plan_scene(plan: Mapping[str, Any], source: str, insertion: np.ndarray, target: np.ndarray,
                     scene_name: str) -> None:
    """A plan file made on the scene with this insertion point and target (its ``scene`` block,
    where present, agrees to 1e-6 mm); else InputError naming the field."""
    info = plan.get("scene") or {}
    for key, value in (("insertion", insertion), ("target", target)):
        if key in info and not np.allclose(np.asarray(info[key], float), value, atol=1e-6):
            raise InputError(source, f"scene.{key}", f"does not match the scene {scene_name}")


def read_solved_plan(file: str | Path) -> dict[str, Any]:
    """A plan file that holds a solution, else InputError naming the file and field: missing,
    not a plan (``format``), or unsolved (``segments``)."""
    if not Path(file).is_file():
        raise InputError(str(file), "", "plan file not found")
    plan = read_json(file)
    if not isinstance(plan, Mapping) or plan.get("format") != PLAN_FORMAT:
        raise InputError(str(file), "format", "not a needle-ompl plan file")
    if not plan.get("segments"):
        raise InputError(str(file), "segments", "the plan holds no solution")
    return dict(plan)
