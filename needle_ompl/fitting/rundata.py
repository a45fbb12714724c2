"""Insertion-run data (``needle-ompl/run``, version 1): one JSON file per run, a folder per dataset.

One run is one insertion of the needle along a commanded path, with what was measured::

    {"format": "needle-ompl/run", "version": 1,
     "name": "run_007",                     # optional, default: the file's stem
     "synthetic": false,                    # optional; true for bench-generated data
     "kappa_max": 0.02,                     # 1/mm, the needle's nominal maximum curvature
     "insertion_speed": 5.0,                # mm/s (depth = speed * time when depths are absent)
     "segments": [                          # the commanded insertion, base -> tip, depth-indexed
        {"length": 40.0, "rotation": "rotating"},
        {"length": 60.0, "rotation": "duty-cycled", "duty_fraction": 0.8,
         "labelled_curvature": 0.0171},     # optional, measured from video (1/mm)
        {"length": 50.0, "rotation": "non-rotating", "curvature": 0.02}],
     "rotation_velocity": {"time": [...], "velocity": [...], "threshold": 0.1},   # optional
     "force": {"time": [...], "depth": [...], "insertion_force": [...]},          # optional
     "shear_depth": 93.2,                   # mm; null or absent: not labelled / did not shear
     "shear_depth_sd": 0.5,                 # mm, optional: the label's error sd (default 0.5)
     "metadata": {...}}                     # optional, free-form, ignored by the fits

Segments: ``length`` > 0 mm. ``rotation`` is ``"rotating"`` (spinning: straight, curvature 0),
``"non-rotating"`` (curvature kappa_max) or ``"duty-cycled"`` with ``duty_fraction`` in (0, 1),
the fraction of time *not* rotating, which commands curvature duty_fraction * kappa_max.
``curvature`` (commanded, 1/mm) defaults to duty_fraction * kappa_max; if given it must be
0 for rotating segments and lie in [0, kappa_max]. The fits use the commanded curvature unless
asked for the labelled one (segments without a label then keep the commanded value).

Force samples: ``insertion_force`` (mN) with ``depth`` (mm, the tip's insertion depth) and/or
``time`` (s, zero when the tip is at depth 0). Missing depths are speed * time, missing times
depth / speed. Both non-decreasing; depths within [0, total length].

Rotation velocity (rev/s, optional): a step function -- each value holds from its time until
the next (zero-order hold; the first value also holds before its time). The needle counts as
rotating where |velocity| > ``threshold`` (default 0.1 rev/s). Without it, a sample's rotation
state comes from its segment: 0 or 1 for rotating / non-rotating, and for a duty-cycled
segment the time average (duty_fraction non-rotating).

Shearing depth: ``shear_depth`` is where the tissue was seen to shear, with a normal error of sd
``shear_depth_sd`` (mm, >= 0; default ``DEFAULT_SHEAR_DEPTH_SD`` = 0.5 mm, the resolution at
which video frames at 5 mm/s and 10 Hz place the tip; 0: the depth is exact). The
shear-probability fit integrates the shearing depth over that error.

Loaders name the file and field of every problem (:class:`~needle_ompl.errors.InputError`).
A folder is read as every ``*.json`` file in it (not recursively, sorted by name), skipping
the bench's ``needle-ompl/bench-manifest`` file.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..path import read_json, write_json_atomic
from ..validate import mapping, no_unknown_keys, number, require

RUN_FORMAT = "needle-ompl/run"
MANIFEST_FORMAT = "needle-ompl/bench-manifest"
FORMAT_VERSION = 1
ROTATIONS = ("rotating", "non-rotating", "duty-cycled")
DEFAULT_ROTATION_THRESHOLD = 0.1
"""rev/s; above it the needle counts as rotating."""
_TOP_KEYS = {"format", "version", "name", "synthetic", "kappa_max", "insertion_speed", "segments",
             "rotation_velocity", "force", "shear_depth", "shear_depth_sd", "metadata"}
_SEG_KEYS = {"length", "rotation", "duty_fraction", "curvature", "labelled_curvature"}
_TOL = 1e-9
DEFAULT_SHEAR_DEPTH_SD = 0.5
"""mm: the labelled shearing depth's error sd when a run does not give ``shear_depth_sd``."""


@dataclass(frozen=True)
class Segment:
    """One commanded piece: length (mm), commanded curvature (1/mm), rotation state."""

    length: float
    curvature: float
    rotation: str
    duty_fraction: float
    labelled_curvature: float | None = None


@dataclass(frozen=True, eq=False)
class Run:
    """One insertion run; arrays are float64, ``shear_depth`` None when unlabelled / no shear."""

    name: str
    kappa_max: float
    insertion_speed: float
    segments: tuple[Segment, ...]
    depth: np.ndarray
    time: np.ndarray
    insertion_force: np.ndarray
    shear_depth: float | None = None
    rotation_time: np.ndarray | None = None
    rotation_velocity: np.ndarray | None = None
    rotation_threshold: float = DEFAULT_ROTATION_THRESHOLD
    synthetic: bool = False
    metadata: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""
    shear_depth_sd: float | None = None

    @property
    def depth_sd(self) -> float:
        """The labelled depth's error sd (mm): ``shear_depth_sd``, else the default."""
        return DEFAULT_SHEAR_DEPTH_SD if self.shear_depth_sd is None else self.shear_depth_sd

    @property
    def length(self) -> np.ndarray:
        return np.array([s.length for s in self.segments])

    @property
    def total_length(self) -> float:
        """The commanded insertion length (mm); the run may have stopped earlier at shearing."""
        return float(self.length.sum())

    @property
    def n_samples(self) -> int:
        return int(self.insertion_force.size)

    def curvature(self, source: str = "commanded") -> np.ndarray:
        """Per-segment curvature: ``"commanded"``, or ``"labelled"`` where a label exists."""
        if source == "commanded":
            return np.array([s.curvature for s in self.segments])
        if source == "labelled":
            return np.array([s.curvature if s.labelled_curvature is None else s.labelled_curvature
                             for s in self.segments])
        raise ValueError(f"curvature source must be 'commanded' or 'labelled', got {source!r}")

    def segment_at(self, depth: np.ndarray) -> np.ndarray:
        """Index of the segment holding the tip at each depth (a join belongs to the earlier one)."""
        ends = np.cumsum(self.length)
        return np.minimum(np.searchsorted(ends, np.asarray(depth, float), side="left"),
                          len(self.segments) - 1)

    def rotating_at(self, time: np.ndarray) -> np.ndarray | None:
        """Whether the needle spins at each time, from the velocity series (None without one)."""
        if self.rotation_time is None or self.rotation_velocity is None:
            return None
        k = np.clip(np.searchsorted(self.rotation_time, np.asarray(time, float), side="right") - 1,
                    0, self.rotation_time.size - 1)
        return np.abs(self.rotation_velocity[k]) > self.rotation_threshold

    def norot_weight(self) -> np.ndarray:
        """Per force sample, the weight of the non-rotating parameter set (0 .. 1).

        1 or 0 from the instantaneous rotation state when the run has a velocity series;
        otherwise the sample's segment decides (duty-cycled: its duty fraction, a time average).
        """
        rot = self.rotating_at(self.time)
        if rot is not None:
            return np.where(rot, 0.0, 1.0)
        duty = np.array([s.duty_fraction for s in self.segments])
        return duty[self.segment_at(self.depth)] if self.n_samples else np.zeros(0)

    def to_dict(self) -> dict[str, Any]:
        """The file form (exact round trip through :func:`from_dict`)."""
        segs = []
        for s in self.segments:
            d: dict[str, Any] = {"length": s.length, "rotation": s.rotation, "curvature": s.curvature}
            if s.rotation == "duty-cycled":
                d["duty_fraction"] = s.duty_fraction
            if s.labelled_curvature is not None:
                d["labelled_curvature"] = s.labelled_curvature
            segs.append(d)
        out: dict[str, Any] = {
            "format": RUN_FORMAT, "version": FORMAT_VERSION, "name": self.name,
            "synthetic": self.synthetic, "kappa_max": self.kappa_max,
            "insertion_speed": self.insertion_speed, "segments": segs,
            "force": {"time": self.time.tolist(), "depth": self.depth.tolist(),
                      "insertion_force": self.insertion_force.tolist()},
            "shear_depth": self.shear_depth,
        }
        if self.shear_depth_sd is not None:
            out["shear_depth_sd"] = self.shear_depth_sd
        if self.rotation_time is not None and self.rotation_velocity is not None:
            out["rotation_velocity"] = {"time": self.rotation_time.tolist(),
                                        "velocity": self.rotation_velocity.tolist(),
                                        "threshold": self.rotation_threshold}
        if self.metadata:
            out["metadata"] = dict(self.metadata)
        return out


def _array(source: str, field_: str, value: Any, *, minimum: float | None = None) -> np.ndarray:
    if not isinstance(value, list):
        raise InputError(source, field_, f"expected a list of numbers, got {type(value).__name__}")
    return np.array([number(source, f"{field_}[{i}]", v, minimum=minimum) for i, v in enumerate(value)],
                    dtype=float)


def _nondecreasing(source: str, field_: str, x: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(x) < 0)
    if bad.size:
        raise InputError(source, f"{field_}[{bad[0] + 1}]", "must not decrease")


def _segment(source: str, i: int, obj: Any, kappa_max: float) -> Segment:
    pre = f"segments[{i}]."
    obj = mapping(source, f"segments[{i}]", obj)
    no_unknown_keys(source, obj, _SEG_KEYS, pre)
    length = number(source, pre + "length", require(source, obj, "length", pre), minimum=0.0, strict=True)
    rotation = require(source, obj, "rotation", pre)
    if rotation not in ROTATIONS:
        raise InputError(source, pre + "rotation", f"must be one of {', '.join(ROTATIONS)}; got {rotation!r}")
    fixed = {"rotating": 0.0, "non-rotating": 1.0}.get(rotation)
    if fixed is None:
        duty = number(source, pre + "duty_fraction", require(source, obj, "duty_fraction", pre))
        if not 0.0 < duty < 1.0:
            raise InputError(source, pre + "duty_fraction", f"must be strictly between 0 and 1, got {duty:g}")
    else:
        duty = number(source, pre + "duty_fraction", obj.get("duty_fraction", fixed))
        if duty != fixed:
            raise InputError(source, pre + "duty_fraction",
                             f"a {rotation} segment has {fixed:g}, got {duty:g}")
    if "curvature" in obj:
        kappa = number(source, pre + "curvature", obj["curvature"], minimum=0.0,
                       maximum=kappa_max * (1 + _TOL))
        if rotation == "rotating" and kappa != 0.0:
            raise InputError(source, pre + "curvature", f"a rotating segment is straight (0), got {kappa:g}")
    else:
        kappa = duty * kappa_max
    lab = obj.get("labelled_curvature")
    lab = None if lab is None else number(source, pre + "labelled_curvature", lab, minimum=0.0)
    return Segment(length, kappa, rotation, duty, lab)


def from_dict(obj: Any, source: str, default_name: str = "run") -> Run:
    """Parse and check one run; every problem names ``source`` and the field."""
    obj = mapping(source, "", obj)
    fmt = require(source, obj, "format")
    if fmt != RUN_FORMAT:
        raise InputError(source, "format", f"expected {RUN_FORMAT!r}, got {fmt!r}")
    version = require(source, obj, "version")
    if version != FORMAT_VERSION:
        raise InputError(source, "version", f"unsupported version {version!r} (expected {FORMAT_VERSION})")
    no_unknown_keys(source, obj, _TOP_KEYS)
    name = obj.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise InputError(source, "name", f"expected a non-empty string, got {name!r}")
    synthetic = obj.get("synthetic", False)
    if not isinstance(synthetic, bool):
        raise InputError(source, "synthetic", f"expected true or false, got {synthetic!r}")
    kmax = number(source, "kappa_max", require(source, obj, "kappa_max"), minimum=0.0, strict=True)
    speed = number(source, "insertion_speed", require(source, obj, "insertion_speed"),
                   minimum=0.0, strict=True)
    raw_segs = require(source, obj, "segments")
    if not isinstance(raw_segs, list) or not raw_segs:
        raise InputError(source, "segments", "expected a non-empty list of segments")
    segments = tuple(_segment(source, i, s, kmax) for i, s in enumerate(raw_segs))
    total = sum(s.length for s in segments)
    depth, time, f_ins = _force(source, obj.get("force"), speed, total)
    shear = obj.get("shear_depth")
    if shear is not None:
        shear = number(source, "shear_depth", shear, minimum=0.0, strict=True, maximum=total * (1 + _TOL))
    shear_sd = obj.get("shear_depth_sd")
    if shear_sd is not None:
        shear_sd = number(source, "shear_depth_sd", shear_sd, minimum=0.0)
    rot_t, rot_v, thr = _rotation(source, obj.get("rotation_velocity"))
    meta = obj.get("metadata", {})
    meta = dict(mapping(source, "metadata", meta))
    return Run(name, kmax, speed, segments, depth, time, f_ins, shear, rot_t, rot_v, thr, synthetic,
               meta, source, shear_sd)


def _force(source: str, obj: Any, speed: float, total: float) -> tuple[np.ndarray, ...]:
    if obj is None:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    obj = mapping(source, "force", obj)
    no_unknown_keys(source, obj, {"time", "depth", "insertion_force"}, "force.")
    f_ins = _array(source, "force.insertion_force", require(source, obj, "insertion_force", "force."))
    if "depth" not in obj and "time" not in obj:
        raise InputError(source, "force.depth", "missing (give force.depth or force.time)")
    depth = time = None
    for key in ("depth", "time"):
        if key in obj:
            arr = _array(source, f"force.{key}", obj[key], minimum=0.0)
            if arr.size != f_ins.size:
                raise InputError(source, f"force.{key}",
                                 f"has {arr.size} values but force.insertion_force has {f_ins.size}")
            _nondecreasing(source, f"force.{key}", arr)
            depth, time = (arr, time) if key == "depth" else (depth, arr)
    depth = speed * time if depth is None else depth
    time = depth / speed if time is None else time
    beyond = np.flatnonzero(depth > total * (1 + _TOL) + _TOL)
    if beyond.size:
        raise InputError(source, f"force.depth[{beyond[0]}]",
                         f"{depth[beyond[0]]:g} mm is beyond the commanded length {total:g} mm")
    return depth, time, f_ins


def _rotation(source: str, obj: Any) -> tuple[np.ndarray | None, np.ndarray | None, float]:
    if obj is None:
        return None, None, DEFAULT_ROTATION_THRESHOLD
    obj = mapping(source, "rotation_velocity", obj)
    no_unknown_keys(source, obj, {"time", "velocity", "threshold"}, "rotation_velocity.")
    t = _array(source, "rotation_velocity.time", require(source, obj, "time", "rotation_velocity."))
    v = _array(source, "rotation_velocity.velocity", require(source, obj, "velocity", "rotation_velocity."))
    if t.size == 0 or t.size != v.size:
        raise InputError(source, "rotation_velocity.velocity",
                         f"needs as many values as rotation_velocity.time (>= 1), got {v.size} and {t.size}")
    _nondecreasing(source, "rotation_velocity.time", t)
    thr = number(source, "rotation_velocity.threshold", obj.get("threshold", DEFAULT_ROTATION_THRESHOLD),
                 minimum=0.0)
    return t, v, thr


def load(path: str | Path) -> Run:
    """Read one run file."""
    path = Path(path)
    return from_dict(read_json(path), str(path), path.stem)


def _is_manifest(obj: Any) -> bool:
    return isinstance(obj, Mapping) and obj.get("format") == MANIFEST_FORMAT


def run_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand folders to their ``*.json`` files (sorted); files stay as given."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.glob("*.json")))
        elif p.exists():
            out.append(p)
        else:
            raise InputError(str(p), "", "no such file or folder")
    return out


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    """Every run in the given files and folders; names must be unique; at least one run."""
    paths = list(paths)
    runs: list[Run] = []
    seen: dict[str, str] = {}
    for f in run_files(paths):
        obj = read_json(f)
        if _is_manifest(obj):
            continue
        run = from_dict(obj, str(f), f.stem)
        if run.name in seen:
            raise InputError(str(f), "name", f"run name {run.name!r} also used by {seen[run.name]}")
        seen[run.name] = str(f)
        runs.append(run)
    if not runs:
        raise InputError(", ".join(map(str, paths)) or "DATA", "", f"no {RUN_FORMAT} files found")
    return runs


def common_kappa_max(runs: list[Run]) -> float:
    """The runs' shared nominal kappa_max; an error names the first run that differs."""
    k = runs[0].kappa_max
    for r in runs[1:]:
        if not math.isclose(r.kappa_max, k, rel_tol=1e-9):
            raise InputError(r.source or r.name, "kappa_max",
                             f"{r.kappa_max:g} differs from {k:g} in {runs[0].name} (pass --kappa-max)")
    return k


def save(path: str | Path, run: Run) -> None:
    """Write one run file atomically."""
    write_json_atomic(path, run.to_dict())
