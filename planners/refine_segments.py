"""Where a plan's segments fall: the start of each refinement round after one without a gain.

Refinement moves a plan's curvatures, bend angles and lengths, but not how many segments it
has. A round that gains nothing is followed by one from the same curve with more segments
(:func:`split_segments`, the longest halved: more freedom, the same plan) up to
:data:`MAX_SEGMENTS`. A converged plan can still hold two neighbours of nearly one curvature
(moving length between them changes nothing: a flat direction SLSQP does not leave) while
another part of it lacks segments; :func:`remeshed` merges such neighbours, and the rounds
that split the plan back up put the freed segments where the longest are. The curvature
vector of segment j is kappa_j (cos phi_j, sin phi_j) in the parallel-transported frame
(:mod:`needle_ompl.geometry`), so the jump between segments i and i+1 is

    J_i = | kappa_i e^{i phi_i} - kappa_{i+1} e^{i phi_{i+1}} |,

and one constant curvature in their place moves the curvature by J_i l_i l_{i+1} / (l_i + l_{i+1})
(integrated over both).
"""

from __future__ import annotations

import math

import numpy as np

from needle_ompl.path import NeedlePath

MIN_SEGMENTS = 4
MORE_SEGMENTS = 1.5
"""Each round without a gain multiplies the segment count by this (at least two more)."""
MAX_ROUNDS_MORE = 3
"""Rounds in a row without a gain before refinement of a plan ends."""
MAX_SEGMENTS = 24
"""More segments stop here (a solve's cost grows as n^3)."""
REMESH_SHARE = 8
"""The r-th remesh of a plan of n segments merges r ceil(n / REMESH_SHARE) pairs."""


def more_segments(n: int, level: int) -> int:
    """The segment count after ``level`` rounds without a gain: n MORE_SEGMENTS^level, at
    least n + 2 level."""
    return max(n + 2 * level, math.ceil(n * MORE_SEGMENTS**level))


def split_segments(path: NeedlePath, count: int) -> NeedlePath:
    """The same curve with its longest segments halved until it has ``count`` segments."""
    kap, phi, ell = list(path.curvature), list(path.bend_angle), list(path.length)
    while len(ell) < count:
        i = int(np.argmax(ell))
        kap.insert(i, kap[i])
        phi.insert(i, phi[i])
        ell[i] /= 2.0
        ell.insert(i, ell[i])
    return NeedlePath(np.array(kap), np.array(phi), np.array(ell), path.start_position, path.start_rotation)


def remeshed(path: NeedlePath, merges: int) -> NeedlePath:
    """The plan with ``merges`` times the neighbours that move least when merged (module
    docstring) merged into one segment of their length-weighted mean curvature vector (at
    least two segments left). Not the same curve: the caller's program reconnects it and its
    checks decide."""
    z = list(path.curvature * np.exp(1j * path.bend_angle))
    ell = list(path.length)
    for _ in range(min(merges, len(ell) - 2)):
        lengths = np.array(ell)
        moved = np.abs(np.diff(np.array(z))) * lengths[:-1] * lengths[1:] / (lengths[:-1] + lengths[1:])
        i = int(np.argmin(moved))
        total = ell[i] + ell[i + 1]
        z[i: i + 2] = [(z[i] * ell[i] + z[i + 1] * ell[i + 1]) / total]
        ell[i: i + 2] = [total]
    zs = np.array(z)
    return NeedlePath(np.abs(zs), np.angle(zs), np.array(ell), path.start_position, path.start_rotation)


def round_start(path: NeedlePath, level: int) -> NeedlePath | None:
    """The plan a refinement round starts from after ``level`` rounds without a gain from
    ``path``: the plan itself (level 0); split to :func:`more_segments` (at most
    :data:`MAX_SEGMENTS`), the same plan when that adds none (a fresh start); None after
    :data:`MAX_ROUNDS_MORE` levels or once a level would start as the last did. A plan in
    heterogeneous tissue keeps its segments (the tissue's own cuts)."""
    if level == 0:
        return path
    if level > MAX_ROUNDS_MORE:
        return None
    if path.tissue is not None:
        return path if level == 1 else None
    n = path.n_segments

    def count(k: int) -> int:
        return n if k == 0 else min(MAX_SEGMENTS, more_segments(n, k))

    if level > 1 and count(level) == count(level - 1):
        return None
    return split_segments(path, count(level))
