"""The paper's random sphere scenes: one fixed insertion site and target, random spheres.

The paper fixes part of its protocol: sphere radii uniform in [2, 10] mm, centres uniform in
the workspace, spheres containing the start or the goal rejected, at least four spheres, then
more while the "trivial solution" (a single constant-curvature path from start to goal) stays
free; a 1 mm needle with 1 mm clearance; the start position and the goal pose fixed. It leaves
the rest open; :class:`SphereProtocol` makes those choices explicit (defaults = this
project's protocol since the first study):

- ``insertion_cone``: None (default) lets the needle enter the origin in any direction (the
  paper fixes the start *position*); an angle (rad) confines it to that cone about +z;
- ``target_direction``: ``"fixed"`` (default: the trivial solution's tangent at its end, the
  paper's goal *pose*) or ``"free"`` (the needle may arrive from any direction);
- ``trivial``: ``"arc"`` (default: kappa = 0.005 /mm, a quarter of kappa_max, bend angle
  0.6 rad) or ``"line"`` (straight along +z), of length ``depth`` from the origin entering
  along +z; the target is its end;
- ``width`` (mm, default 80): the workspace spans x, y in [-width/2, width/2];
- ``depth`` (mm, default 118): the trivial solution's length; the workspace spans
  z in [-5, 135 depth / 118] (the default [-5, 135]).

A sphere is rejected if it comes within the tube radius (needle diameter/2 + clearance) of the
insertion site or the target. The first four are always kept; after that spheres are added
while the trivial path is still collision-free, so every scene blocks the trivial solution.
Seeded and deterministic; the default protocol gives the same scenes as before it existed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from needle_ompl.errors import InputError
from needle_ompl.geometry import arc_apply, arc_points
from needle_ompl.params import DEFAULT_PRESET, PRESETS
from needle_ompl.scene import Needle, Scene, check_feasible
from needle_ompl.world.collision import CHECK_SPACING
from needle_ompl.world.obstacles import Sphere

TRIVIAL_ARC = (0.005, 0.6)
"""(kappa, bend angle) of the trivial single-arc solution from the insertion site."""
MIN_SPHERES = 4
MAX_SPHERES = 400
RADIUS_RANGE = (2.0, 10.0)
Z_LOW = -5.0


@dataclass(frozen=True)
class SphereProtocol:
    """The generator's open choices (module docstring); units mm and rad."""

    insertion_cone: float | None = None
    target_direction: str = "fixed"
    trivial: str = "arc"
    width: float = 80.0
    depth: float = 118.0

    def __post_init__(self) -> None:
        if self.insertion_cone is not None and not 0.0 < self.insertion_cone < math.pi / 2:
            raise InputError("--insertion-cone", "", f"must lie in (0, pi/2) rad, got {self.insertion_cone}")
        if self.target_direction not in ("fixed", "free"):
            raise InputError("--target-direction", "", f"fixed or free, got {self.target_direction!r}")
        if self.trivial not in ("arc", "line"):
            raise InputError("--trivial", "", f"arc or line, got {self.trivial!r}")
        for name in ("width", "depth"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 10.0):
                raise InputError(f"--{name}", "", f"must be a length above 10 mm, got {value}")
        reach = float(np.abs(trivial_points(self)[:, :2]).max())
        if reach >= self.width / 2.0 - 1.0:
            raise InputError("--width", "", f"{self.width:g} mm leaves the trivial solution (it reaches "
                             f"{reach:.1f} mm off axis) no room inside the workspace")

    @classmethod
    def from_dict(cls, obj: dict[str, Any] | None) -> SphereProtocol:
        return cls(**(obj or {}))

    def changes(self) -> dict[str, Any] | None:
        """The fields that differ from the default protocol (None when it is the default)."""
        default = SphereProtocol()
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if getattr(self, f.name) != getattr(default, f.name)}
        return out or None

    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        h = self.width / 2.0
        return np.array([-h, -h, Z_LOW]), np.array([h, h, 135.0 * self.depth / 118.0])

    @property
    def trivial_control(self) -> tuple[float, float, float]:
        """(kappa, bend angle, length) of the trivial solution from the origin along +z."""
        kappa, phi = TRIVIAL_ARC if self.trivial == "arc" else (0.0, 0.0)
        return kappa, phi, self.depth


def trivial_points(protocol: SphereProtocol, spacing: float = CHECK_SPACING) -> np.ndarray:
    """Centreline of the trivial single-arc solution."""
    kappa, phi, length = protocol.trivial_control
    s = np.linspace(0.0, length, int(np.ceil(length / spacing)) + 1)
    return arc_points(np.zeros(3), np.eye(3), kappa, phi, s)[0]


def target_pose(protocol: SphereProtocol) -> tuple[np.ndarray, np.ndarray]:
    """The target position and the needle's direction there (end of the trivial solution)."""
    p, R = arc_apply(np.zeros(3), np.eye(3), *protocol.trivial_control)
    return p, R[:, 2]


DEFAULT_PROTOCOL = SphereProtocol()
WORKSPACE_LOW, WORKSPACE_HIGH = DEFAULT_PROTOCOL.workspace


def random_spheres_scene(seed: int, needle: Needle | None = None, force_model: str = DEFAULT_PRESET,
                         name: str | None = None, protocol: SphereProtocol = DEFAULT_PROTOCOL) -> Scene:
    """One scene of the study (deterministic in ``seed`` and ``protocol``)."""
    needle = needle or Needle(kappa_max=0.02, diameter=1.0, clearance=1.0, max_length=200.0)
    rng = np.random.default_rng(seed)
    low, high = protocol.workspace
    insertion = np.zeros(3)
    target, direction = target_pose(protocol)
    path = trivial_points(protocol)
    r_tube = needle.tube_radius
    spheres: list[Sphere] = []
    blocked = False
    while len(spheres) < MIN_SPHERES or not blocked:
        if len(spheres) >= MAX_SPHERES:
            break
        radius = float(rng.uniform(*RADIUS_RANGE))
        centre = rng.uniform(low, high)
        if min(np.linalg.norm(centre - insertion), np.linalg.norm(centre - target)) <= radius + r_tube:
            continue
        spheres.append(Sphere(centre, radius))
        if np.min(np.linalg.norm(path - centre, axis=1)) - radius <= r_tube:
            blocked = True
    model = dataclasses.replace(PRESETS[force_model], kappa_max=needle.kappa_max)
    cone = protocol.insertion_cone
    scene = Scene(needle, insertion, target, direction if protocol.target_direction == "fixed" else None,
                  tuple(spheres), model, low, high, 0.5,
                  None if cone is None else np.array([0.0, 0.0, 1.0]), cone,
                  name or f"random-spheres-{seed}", f"random-spheres:{seed}")
    check_feasible(scene)
    return scene
