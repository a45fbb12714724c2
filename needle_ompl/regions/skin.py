"""Entry anywhere on the skin: an insertion region that is the body surface itself.

Scene file::

    insertion: {region: skin,
                position: [x, y, z],     # reference point: the mark of ``within``, else the
                                         # admissible skin point nearest the target (written)
                tolerance: 0.5,
                max_angle: 0.35,         # largest angle to the inward skin normal (rad)
                body: {image: SEG, structure: body}     # or {image: SEG, structures: all}
                                                        # or {ct: CT.nrrd, threshold: -300}
                within: {point: [x, y, z], radius: 40}} # optional: entry near a marked point

The body (:mod:`needle_ompl.anatomy.body`) gives the depth field D (mm under the skin, > 0
inside); the skin is D = 0 and its inward normal n = grad D / |grad D|. The **admissible
entry points** are the skin points (the midpoints of the faces between a body voxel and an
outside voxel, where D = 0; not the faces of the image's border, where the image cuts the
body: not skin) that lie within ``max_length`` of the target and, when given,
within ``within``, keep more than the tube radius from every obstacle, and lie outside the
balls a caller excludes (:meth:`SkinRegion.without`, for alternative plans). Structures that
must not be crossed under the skin (ribs) are obstacles of the scene.

A plan enters at an admissible point x with needle direction z when the angle between z and
n(x) is at most ``max_angle`` (and so is the angle to the normal of the skin smoothed over
:data:`SMOOTH` voxels: n follows the voxels' staircase), and every point of the shaft after x lies in the body
(D >= -:data:`INSIDE_SLACK`). The backward search connects a tip frame (p, R) to the point
where its backward tangent line p - t z leaves the body (a straight last arc) if that point is
admissible, else to the admissible point nearest it; goal samples are uniform over the
admissible points.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..anatomy.body import BODY_HU
from ..anatomy.body_field import Body
from ..errors import InputError
from ..geometry import arc_points
from ..validate import mapping, no_unknown_keys, number, require, vector

INSIDE_SLACK = 0.1
"""mm: how far outside the body surface (D = 0, the voxel faces) a shaft point may lie."""
SNAP = 1.0
"""Voxels: a skin point this close (in units of the largest spacing) to an admissible point
counts as on the admissible surface (:meth:`SkinRegion.distance`)."""
SMOOTH = 2.0
"""Voxels: the scale of the smoothed skin normal. On a voxel surface the field's own gradient
follows the staircase (on an elliptic cylinder of 1.5 x 1.5 x 2.5 mm voxels it lies up to
0.63 rad from the true normal); central differences 2 voxels apart stay within 0.23 rad. An
entry must lie within the angle of both."""
NEAR_SHARE = 0.5
"""Share of the goal samples drawn near the target (:meth:`SkinRegion.sample`)."""
NEAR_SD = 0.02
"""Their rank's spread, as a share of the admissible points."""


@dataclass(frozen=True)
class BodySource:
    """Where the body comes from (:mod:`needle_ompl.anatomy.body`): a segmentation ``image``
    with a ``structure`` (None: the union of all), or a ``ct`` with a ``threshold``; the
    paths as the scene file writes them and resolved."""

    image: str | None = None
    structure: str | None = None
    ct: str | None = None
    threshold: float | None = None
    base_dir: Path | None = None

    def resolved(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() or self.base_dir is None else self.base_dir / p

    def to_dict(self) -> dict[str, Any]:
        if self.ct is not None:
            return {"ct": self.ct, **({} if self.threshold is None else {"threshold": self.threshold})}
        return {"image": self.image, **({"structure": self.structure} if self.structure is not None
                                         else {"structures": "all"})}

    def key(self) -> dict[str, Any]:
        """What of the source the body depends on besides its files' content."""
        if self.ct is not None:
            return {"ct": BODY_HU if self.threshold is None else self.threshold}
        return {"structure": self.structure}

    def segmentation(self, source: str, obstacles=()):
        """The segmentation of ``image`` (one an obstacle of ``obstacles`` has opened already)."""
        from ..anatomy.catalogue import open_segmentation
        from ..anatomy.field_cache import FieldCache

        path = self.resolved(str(self.image))
        if not path.exists():
            raise InputError(source, "insertion.body.image", f"no such file {path}")
        seg = next((ob.segmentation for ob in obstacles if getattr(ob, "path", None) is not None
                    and Path(ob.path).resolve() == path.resolve()), None)
        return open_segmentation(path, None, FieldCache(path.parent)) if seg is None else seg

    def content(self, source: str, obstacles=()) -> tuple[str, Path]:
        """(hash of the body's files' bytes, the folder of its image)."""
        from ..anatomy.field_cache import content_hash
        from ..anatomy.reading import source_files

        if self.ct is not None:
            path = self.resolved(self.ct)
            return content_hash(source_files(path)), path.parent
        seg = self.segmentation(source, obstacles)
        return str(seg.content), Path(seg.source).parent

    def mask(self, source: str, obstacles=(), reach: tuple[np.ndarray, np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """(body mask, affine) of the image, or of the axial slices whose voxels can lie in the
        world box ``reach`` (:func:`needle_ompl.anatomy.body.axial_slab`: the holes are filled
        per axial slice, so cutting across that axis changes nothing else)."""
        from ..anatomy.body import axial_slab, c_order, coarsen, ct_body, fill_axial
        from ..anatomy.grid import box_affine

        if self.ct is not None:
            threshold = BODY_HU if self.threshold is None else self.threshold
            return ct_body(self.resolved(self.ct), threshold, reach)
        seg = self.segmentation(source, obstacles)
        slab = None if reach is None else axial_slab(seg.shape, seg.affine, *reach)
        if self.structure is not None:
            mask = seg.mask(seg.find([self.structure], source, "insertion.body.structure"), slab)
        else:  # every structure: every labelled voxel of every layer
            layers = sorted({s.layer for s in seg.structures})
            mask = np.asarray(seg.layer(layers[0], slab))
            for layer in layers[1:]:
                mask = (mask != 0) | (np.asarray(seg.layer(layer, slab)) != 0)
        mask, affine = coarsen(*c_order(mask, seg.affine if slab is None else box_affine(seg.affine, slab)))
        return fill_axial(mask, affine), affine


class SkinRegion:
    """The admissible skin of ``spec`` (module docstring) on ``body`` (its ``depth`` field and
    mask): admissible ``points`` (m, 3) with inward unit ``normals`` (m, 3), the reference point
    ``center`` and the body grid's largest voxel ``spacing`` (mm)."""

    is_patch = True
    direction = None
    radius = 0.0

    def __init__(self, spec: SkinSpec, body: Body, points: np.ndarray, normals: np.ndarray,
                 tolerance: float, center: np.ndarray, target: np.ndarray,
                 excluded: tuple[tuple[np.ndarray, float], ...] = ()) -> None:
        from scipy.spatial import cKDTree

        self.spec, self.body, self.depth, self.points, self.normals = spec, body, body.depth, points, normals
        self.target = target
        self.by_distance = np.argsort(np.linalg.norm(points - target, axis=1), kind="stable")
        self.max_angle, self.tolerance, self.center = spec.max_angle, tolerance, center
        self.spacing = body.spacing
        self.excluded = excluded
        self.cos_max = math.cos(self.max_angle)
        self.tree = cKDTree(points)

    # -- the admissible surface ---------------------------------------------------------------

    def normal(self, p: np.ndarray) -> np.ndarray:
        """Inward unit normal grad D / |grad D| at p."""
        g = self.depth.gradient(np.asarray(p, float)[None, :])[0]
        return g / max(float(np.linalg.norm(g)), 1e-12)

    def smooth_normal(self, p: np.ndarray) -> np.ndarray:
        """The inward normal of the skin smoothed over SMOOTH voxels (central differences of D
        that far apart), which follows the body's shape rather than its voxel staircase."""
        g = self.depth.gradient(np.asarray(p, float)[None, :], SMOOTH * self.spacing)[0]
        return g / max(float(np.linalg.norm(g)), 1e-12)

    def admits(self, p: np.ndarray, z: np.ndarray) -> bool:
        """Needle direction z at entry point p lies within ``max_angle`` of the inward normal,
        both the field's own (:meth:`normal`) and the smoothed one (:meth:`smooth_normal`)."""
        return float(self.normal(p) @ z) >= self.cos_max and float(self.smooth_normal(p) @ z) >= self.cos_max

    def admits_direction(self, z: np.ndarray) -> bool:  # noqa: ARG002 - point-free form: see admits
        return True

    def _allowed(self, x: np.ndarray) -> bool:
        return all(float(np.linalg.norm(x - c)) >= r for c, r in self.excluded)

    def aim(self, p: np.ndarray, R: np.ndarray) -> np.ndarray | None:
        """Where the backward tangent line of (p, R) leaves the body, if admissible (on the
        admissible surface, entered within the angle); else the admissible point nearest it;
        None if the line does not leave the body inside the field's grid."""
        z = R[:, 2]
        t = self.depth.ray_exit(p, -z, 1e4)
        if t < 0.0:
            return None
        x = p - t * z
        gap, j = self.tree.query(x)
        if gap <= SNAP * self.spacing and self._allowed(x) and self.admits(x, z):
            return x
        return self.points[j]

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A goal sample: an admissible point, uniformly or (with probability NEAR_SHARE) of
        rank |N(0, NEAR_SD)| x m among them by distance from the target (short needles first:
        the straight ones cost nothing and the shortest of them is the best)."""
        m = self.points.shape[0]
        if rng.random() < NEAR_SHARE:
            return self.points[self.by_distance[min(m - 1, int(abs(rng.normal()) * NEAR_SD * m))]]
        return self.points[int(rng.integers(m))]

    def distance(self, p: np.ndarray) -> float:
        """|D(p)| plus how much farther than SNAP voxels p lies from the admissible points:
        0 on the admissible skin."""
        p = np.asarray(p, float)
        gap, _ = self.tree.query(p)
        return abs(float(self.depth.clearance(p[None, :])[0])) + max(0.0, float(gap) - SNAP * self.spacing)

    def contains(self, p: np.ndarray) -> bool:
        return self.distance(p) <= self.tolerance

    def inside(self, p: np.ndarray) -> bool:
        """p lies in the body (D >= -INSIDE_SLACK)."""
        return float(self.depth.clearance(np.asarray(p, float)[None, :])[0]) >= -INSIDE_SLACK

    def arc_inside(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float,
                   spacing: float = 0.5) -> bool:
        """Every sample (<= spacing apart) of the arc of signed length lies in the body."""
        count = max(1, math.ceil(abs(length) / spacing))
        pts, _ = arc_points(p, R, kappa, phi, np.linspace(0.0, length, count + 1))
        return bool(np.all(self.depth.clearance(pts) >= -INSIDE_SLACK))

    def entry(self, p: np.ndarray, z: np.ndarray) -> dict[str, Any]:
        """What a plan records of its entry: the point, the inward normal, the angle (rad)."""
        n = self.normal(p)
        return {"point": np.asarray(p, float).tolist(), "normal": n.tolist(),
                "angle": float(math.acos(max(-1.0, min(1.0, float(n @ z)))))}

    def without(self, point: np.ndarray, radius: float) -> SkinRegion:
        """This region with the ball of ``radius`` around ``point`` excluded."""
        keep = np.linalg.norm(self.points - point, axis=1) >= radius
        if not keep.any():
            raise InputError("--alternatives", "", "no admissible skin point is left")
        return SkinRegion(self.spec, self.body, self.points[keep], self.normals[keep],
                          self.tolerance, self.center, self.target,
                          (*self.excluded, (np.asarray(point, float), float(radius))))


@dataclass(frozen=True)
class SkinSpec:
    """A skin region as the scene file gives it (module docstring)."""

    body: BodySource
    max_angle: float
    within: tuple[np.ndarray, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"region": "skin", "max_angle": self.max_angle, "body": self.body.to_dict()}
        if self.within is not None:
            out["within"] = {"point": self.within[0].tolist(), "radius": self.within[1]}
        return out


def build_region(spec: SkinSpec, body: Body, source: str, target: np.ndarray, max_length: float,
                 tolerance: float, keep_clear, center: np.ndarray | None = None) -> SkinRegion:
    """The region of ``spec`` for a target and needle: the body's skin points within max_length
    of the target where ``keep_clear(points)`` (m,) holds; ``center`` (default: the mark of
    ``within``, else the admissible point nearest the target) is its reference point."""
    if not float(body.depth.clearance(np.asarray(target, float)[None, :])[0]) > 0.0:
        raise InputError(source, "target.position", "lies outside the body")
    points, normals = body.points, body.normals
    ok = np.linalg.norm(points - target, axis=1) <= max_length
    if spec.within is not None:
        ok &= np.linalg.norm(points - spec.within[0], axis=1) <= spec.within[1]
    ok[ok] = keep_clear(points[ok])
    if not ok.any():
        where = " and within insertion.within" if spec.within is not None else ""
        raise InputError(source, "insertion", "no admissible skin point: none lies within the needle's "
                         f"max_length of the target{where} clear of the obstacles")
    points, normals = points[ok], normals[ok]
    if center is None:
        center = (spec.within[0] if spec.within is not None
                  else points[int(np.argmin(np.linalg.norm(points - target, axis=1)))])
    return SkinRegion(spec, body, points, normals, tolerance, np.asarray(center, float),
                      np.asarray(target, float))


def parse_spec(source: str, ins: dict[str, Any], base_dir: Path | None) -> SkinSpec:
    """The ``insertion`` mapping of a skin region (module docstring), checked."""
    no_unknown_keys(source, ins, {"region", "position", "tolerance", "max_angle", "body", "within"},
                    "insertion.")
    angle = number(source, "insertion.max_angle", require(source, ins, "max_angle", "insertion."),
                   minimum=0.0, strict=True, maximum=math.pi / 2)
    raw = mapping(source, "insertion.body", require(source, ins, "body", "insertion."))
    no_unknown_keys(source, raw, {"image", "structure", "structures", "ct", "threshold"}, "insertion.body.")
    if "ct" in raw:
        if "image" in raw or "structure" in raw or "structures" in raw:
            raise InputError(source, "insertion.body", "give either ct (and threshold) or image")
        threshold = None if "threshold" not in raw else number(source, "insertion.body.threshold",
                                                                 raw["threshold"])
        body = BodySource(ct=str(raw["ct"]), threshold=threshold, base_dir=base_dir)
    else:
        image = require(source, raw, "image", "insertion.body.")
        if ("structure" in raw) == ("structures" in raw):
            raise InputError(source, "insertion.body", "give structure: NAME or structures: all")
        if "structures" in raw and raw["structures"] != "all":
            raise InputError(source, "insertion.body.structures", f"must be 'all', got {raw['structures']!r}")
        structure = None if "structure" not in raw else str(raw["structure"])
        body = BodySource(image=str(image), structure=structure, base_dir=base_dir)
        if not body.resolved(str(image)).exists():
            raise InputError(source, "insertion.body.image", f"no such file {body.resolved(str(image))}")
    within = None
    if ins.get("within") is not None:
        w = mapping(source, "insertion.within", ins["within"])
        no_unknown_keys(source, w, {"point", "radius"}, "insertion.within.")
        within = (vector(source, "insertion.within.point", require(source, w, "point", "insertion.within.")),
                  number(source, "insertion.within.radius", require(source, w, "radius", "insertion.within."),
                         minimum=0.0, strict=True))
    return SkinSpec(body, angle, within)


def with_region(scene, region: SkinRegion):
    """``scene`` entered through ``region`` instead of its own skin region."""
    return dataclasses.replace(scene, skin=region)
