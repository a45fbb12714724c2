"""The paper's random sphere scenes: one fixed insertion site and target pose, random spheres.

Workspace (mm): x, y in [-40, 40], z in [-5, 135]; the insertion site is the origin with the
needle entering along +z; the target pose is the end of the "trivial solution", one
constant-curvature arc of kappa = 0.005 /mm (a quarter of kappa_max), bend angle 0.6 rad and
length 118 mm from the insertion site, so the target lies about 115 mm deep.

Spheres get radii uniform in [2, 10] mm and centres uniform in the workspace; a sphere is
rejected if it comes within the tube radius (needle diameter/2 + clearance) of the insertion
site or the target. The first four are always kept; after that spheres are added while the
trivial arc is still collision-free, so every scene blocks the trivial solution (the paper's
protocol). Seeded and deterministic.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from needle_ompl.collision import CHECK_SPACING
from needle_ompl.geometry import arc_apply, arc_points
from needle_ompl.obstacles import Sphere
from needle_ompl.params import DEFAULT_PRESET, PRESETS
from needle_ompl.scene import Needle, Scene, check_feasible

WORKSPACE_LOW = np.array([-40.0, -40.0, -5.0])
WORKSPACE_HIGH = np.array([40.0, 40.0, 135.0])
TRIVIAL_ARC = (0.005, 0.6, 118.0)
"""(kappa, bend angle, length) of the trivial single-arc solution from the insertion site."""
MIN_SPHERES = 4
MAX_SPHERES = 400
RADIUS_RANGE = (2.0, 10.0)


def trivial_arc_points(spacing: float = CHECK_SPACING) -> np.ndarray:
    """Centreline of the trivial single-arc solution."""
    kappa, phi, length = TRIVIAL_ARC
    s = np.linspace(0.0, length, int(np.ceil(length / spacing)) + 1)
    return arc_points(np.zeros(3), np.eye(3), kappa, phi, s)[0]


def target_pose() -> tuple[np.ndarray, np.ndarray]:
    """The fixed target position and insertion direction (end of the trivial arc)."""
    p, R = arc_apply(np.zeros(3), np.eye(3), *TRIVIAL_ARC)
    return p, R[:, 2]


def random_spheres_scene(seed: int, needle: Needle | None = None, force_model: str = DEFAULT_PRESET,
                         name: str | None = None) -> Scene:
    """One scene of the study (deterministic in ``seed``)."""
    needle = needle or Needle(kappa_max=0.02, diameter=1.0, clearance=1.0, max_length=200.0)
    rng = np.random.default_rng(seed)
    insertion = np.zeros(3)
    target, direction = target_pose()
    arc = trivial_arc_points()
    r_tube = needle.tube_radius
    spheres: list[Sphere] = []
    blocked = False
    while len(spheres) < MIN_SPHERES or not blocked:
        if len(spheres) >= MAX_SPHERES:
            break
        radius = float(rng.uniform(*RADIUS_RANGE))
        centre = rng.uniform(WORKSPACE_LOW, WORKSPACE_HIGH)
        if min(np.linalg.norm(centre - insertion), np.linalg.norm(centre - target)) <= radius + r_tube:
            continue
        spheres.append(Sphere(centre, radius))
        if np.min(np.linalg.norm(arc - centre, axis=1)) - radius <= r_tube:
            blocked = True
    model = dataclasses.replace(PRESETS[force_model], kappa_max=needle.kappa_max)
    scene = Scene(needle, insertion, target, direction, tuple(spheres), model,
                  WORKSPACE_LOW.copy(), WORKSPACE_HIGH.copy(), 0.5, None, None,
                  name or f"random-spheres-{seed}", f"random-spheres:{seed}")
    check_feasible(scene)
    return scene
