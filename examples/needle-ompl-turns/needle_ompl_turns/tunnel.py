"""The ``tunnel`` scene: a straight tunnel walled with spheres, blocked by a few spheres inside.

The needle enters at the origin (any direction) and must reach the target (0, 0, length) moving
along +z. The wall is rings of touching spheres of radius ``wall_radius`` whose centres lie on
the circle of radius bore + wall_radius about the z axis (so the wall's inner surface touches
the circle of radius ``bore``), at z = j * length / m for j = 0 .. m, m = ceil(length /
(2 wall_radius)) (rings no more than a diameter apart); each ring holds
n = ceil(pi (bore + wall_radius) / wall_radius) spheres (neighbours no more than a diameter
apart), its first at a random angle. ``blockers`` spheres of radius ``blocker_radius`` sit in
the bore with centres at z uniform in [0.3, 0.7] length and at most bore / 3 off the axis, so
the straight line is blocked and the needle has to steer round them. The workspace is the box
|x|, |y| <= bore + 2 wall_radius, -5 <= z <= length + 5. Deterministic in ``seed``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from needle_ompl.errors import InputError
from needle_ompl.params import DEFAULT_PRESET, PRESETS
from needle_ompl.scene import Needle, Scene, check_feasible
from needle_ompl.world.obstacles import Sphere

BLOCKER_DEPTH = (0.3, 0.7)
"""Range of the blockers' z, as fractions of the length."""


def ring_count(length: float, wall_radius: float) -> int:
    """m: the number of gaps between rings (m + 1 rings)."""
    return math.ceil(length / (2.0 * wall_radius))


def ring_size(bore: float, wall_radius: float) -> int:
    """n: spheres per ring."""
    return math.ceil(math.pi * (bore + wall_radius) / wall_radius)


def tunnel_scene(seed: int, length: float = 100.0, bore: float = 10.0, wall_radius: float = 4.0,
                 blockers: int = 2, blocker_radius: float = 3.0, force_model: str = DEFAULT_PRESET) -> Scene:
    """a tunnel of spheres with blockers inside (seeded; mm)"""
    if seed < 0:
        raise InputError("--seed", "", f"must be >= 0, got {seed}")
    for flag, value, low in (("--length", length, 20.0), ("--bore", bore, 4.0),
                             ("--wall-radius", wall_radius, 1.0), ("--blocker-radius", blocker_radius, 0.5)):
        if not (math.isfinite(value) and value >= low):
            raise InputError(flag, "", f"must be at least {low:g} mm, got {value}")
    if blockers < 0:
        raise InputError("--blockers", "", f"must be >= 0, got {blockers}")
    if force_model not in PRESETS:
        raise InputError("--force-model", "", f"unknown preset {force_model!r} (known: {', '.join(PRESETS)})")
    needle = Needle(kappa_max=0.02, diameter=1.0, clearance=1.0, max_length=2.0 * length)
    if blocker_radius + bore / 3.0 + 2.0 * needle.tube_radius > bore:
        raise InputError("--blocker-radius", "", f"{blocker_radius:g} mm leaves the needle no way past a "
                         f"blocker in a bore of {bore:g} mm")
    rng = np.random.default_rng(seed)
    m, n = ring_count(length, wall_radius), ring_size(bore, wall_radius)
    spheres = []
    for j in range(m + 1):
        a = rng.uniform(0.0, 2.0 * math.pi) + 2.0 * math.pi * np.arange(n) / n
        r = bore + wall_radius
        for x, y in zip(r * np.cos(a), r * np.sin(a), strict=True):
            spheres.append(Sphere(np.array([x, y, j * length / m]), float(wall_radius)))
    for _ in range(blockers):
        z = rng.uniform(*BLOCKER_DEPTH) * length
        off, a = bore / 3.0 * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        spheres.append(Sphere(np.array([off * math.cos(a), off * math.sin(a), z]), float(blocker_radius)))
    h = bore + 2.0 * wall_radius
    model = dataclasses.replace(PRESETS[force_model], kappa_max=needle.kappa_max)
    scene = Scene(needle, np.zeros(3), np.array([0.0, 0.0, length]), np.array([0.0, 0.0, 1.0]),
                  tuple(spheres), model, np.array([-h, -h, -5.0]), np.array([h, h, length + 5.0]),
                  name=f"tunnel-{seed}", source=f"tunnel:{seed}")
    check_feasible(scene)
    return scene
