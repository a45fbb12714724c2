"""NeedleProblem: a Scene plus a cost, as an OMPL ``oc.SimpleSetup`` of the backward search.

OMPL's start state is the target pose (no force track started, cost 0, depth 0; a spread of
directions when the scene leaves the arrival direction free); OMPL's goal is
the insertion site: a state is in the goal region if it lies within the insertion tolerance, or
if one collision-free backward arc with kappa <= kappa_max (and cost within the threshold)
reaches the insertion site exactly. Every condition sits in ``distanceGoal``, which is all the
C++ planners consult. The validity checker enforces bounds, collision, the maximum insertion
length and cost-to-come <= the current threshold ``c_max`` (:class:`Threshold`).

Lifetime: OMPL's C++ side holds the goal and the planners, so they refer back to the problem
weakly (a strong reference would be a cycle through C++ that Python's collector cannot see,
and nanobind reports it as leaked at exit). Keep the NeedleProblem while its ``ss`` is used.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import control as oc

from . import force
from .geometry import arc_apply, arc_to_point, frame_from_direction
from .objective import Edge, SearchObjective
from .path import NeedlePath
from .regions.insertion import region_of
from .scene import Scene
from .space import (
    COST,
    DEPTH,
    MAX_CONTROL_STEPS,
    PROPAGATION_STEP,
    Tracks,
    make_control_space,
    make_propagator,
    make_state_space,
    read_state,
    write_state,
)
from .tissue_field import field_for
from .world.collision import SAFETY_MARGIN, CollisionWorld, world_for

OBJECTIVES = ("force", "length")
"""The built-in costs, which refinement and OMPL's own planners know; any other registered cost
(``needle_ompl.costs``) is a plugin, planned by RG-RRT (:mod:`needle_ompl.objective`)."""
FREE_START_DIRECTIONS = 64
"""OMPL start states for a target that may be reached from any direction."""


def sphere_directions(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere (Fibonacci lattice), (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    a = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


@dataclass
class Threshold:
    """The current cost threshold c_max shared by the validity checker, goal and planners."""

    value: float = math.inf


@dataclass(frozen=True)
class Connection:
    """The last (most proximal) arc of a plan: from a tree node back to the insertion site."""

    kappa: float
    phi: float
    length: float
    tracks: Tracks


class NeedleProblem:
    """Everything a planner needs, numpy side and OMPL side."""

    def __init__(self, scene: Scene, objective: str = "force") -> None:
        self.scene = scene
        self.objective_name = objective
        self.length_cost = objective == "length"
        self.builtin_objective = objective in OBJECTIVES
        self.params = scene.force_model
        self.world: CollisionWorld = world_for(scene.obstacles)
        self.tissue = field_for(scene)
        self.region = region_of(scene)
        self.radius = scene.needle.tube_radius
        self.threshold = Threshold()
        self.free_target_direction = (scene.target_direction is None
                                      or scene.target_max_angle is not None)
        self.target_cone = (
            (np.zeros(3), -2.0) if scene.target_max_angle is None
            else (np.asarray(scene.target_direction, float), math.cos(scene.target_max_angle)))
        """(axis, cos of the largest angle) of the arrival directions a free target admits."""
        self.target_rotation = frame_from_direction(
            scene.target - scene.insertion if scene.target_direction is None else scene.target_direction)
        self.space = make_state_space(scene.bounds_low, scene.bounds_high)
        self.cspace = make_control_space(self.space, scene.needle.kappa_max, scene.needle.max_length)
        self.si = oc.SpaceInformation(self.space, self.cspace)
        self.si.setStatePropagator(make_propagator(self.params, self.length_cost, self.tissue))
        self.si.setPropagationStepSize(PROPAGATION_STEP)
        self.si.setMinMaxControlDuration(1, MAX_CONTROL_STEPS)
        self.si.setStateValidityChecker(_validity_checker(self))
        self.space.registerDefaultProjection(ob.SubspaceProjectionEvaluator(self.space, 0))
        self.si.setup()
        self.ss = oc.SimpleSetup(self.si)
        for R in self.start_rotations():
            start = self.si.allocState()
            write_state(start, scene.target, R, Tracks())
            self.ss.addStartState(start)
        self.ss.setGoal(InsertionGoal(self.si, self))
        self.objective = self.make_objective()
        """The cost (a :class:`~needle_ompl.objective.SearchObjective`): every edge's
        cost-to-come comes from its ``cost_after``."""
        self.ss.setOptimizationObjective(self.objective)

    def start_rotations(self) -> list[np.ndarray]:
        """Tip frames at the target that OMPL's planners start from: the target pose, or with
        a free target direction :data:`FREE_START_DIRECTIONS` directions spread over the
        sphere (those within the target cone, and its axis, when the scene has one; RG-RRT
        instead aims its first edge at each sample)."""
        if not self.free_target_direction:
            return [self.target_rotation]
        spread = sphere_directions(FREE_START_DIRECTIONS)
        if self.scene.target_direction is None:
            return [frame_from_direction(d) for d in spread]
        axis, cos_max = self.target_cone
        return [self.target_rotation] + [frame_from_direction(d) for d in spread
                                         if float(d @ axis) >= cos_max]

    def warm(self) -> None:
        """Run every compiled (numba) check a plan uses once, so their code is loaded during
        setup rather than in the first timed search: the world's point and arc checks, the
        entry-arc geometry and the force step."""
        p, R = np.array(self.scene.target, float), np.array(self.target_rotation, float)
        self.world.clearance(p[None, :])
        self.world.arc_free(p, R, 0.0, 0.0, -1e-3, self.radius)
        self.connection(p, R, Tracks())
        self.edge_forces(-1.0, -1.0, 0.0, p, R, 0.0, 0.0, 1e-3)

    def make_objective(self) -> SearchObjective:
        """The registered cost named ``objective_name`` (InputError: unknown, or not a
        SearchObjective)."""
        from .errors import InputError
        from .plugins import cost_class

        cls = cost_class(self.objective_name)
        if not (isinstance(cls, type) and issubclass(cls, SearchObjective)):
            raise InputError("--cost", "", f"cost plugin {self.objective_name!r} is not a "
                             "needle_ompl.objective.SearchObjective subclass")
        return cls(self.si)

    # -- numpy-side checks shared by every planner ------------------------------------------

    def in_bounds(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.scene.bounds_low) and np.all(p <= self.scene.bounds_high))

    def edge_forces(self, n_rot: float, n_norot: float, cost: float, p: np.ndarray, R: np.ndarray,
                    kappa: float, phi: float, length: float) -> tuple[float, float, float]:
        """Force tracks and bottleneck after the backward edge (kappa, phi, length) from (p, R):
        O(1) in uniform tissue, one step per constant piece in heterogeneous tissue."""
        if self.tissue is not None:
            return self.tissue.edge_step(n_rot, n_norot, cost, p, R, kappa, phi, length)
        return force.edge_update((n_rot, n_norot, cost), kappa, length, self.params)

    def tracks_after(self, t: Tracks, p: np.ndarray, R: np.ndarray, kappa: float, phi: float,
                     length: float, distal: tuple[float, float] | None = None) -> Tracks:
        """Tracks after one more proximal segment from (p, R), its cost-to-come by the
        objective's ``cost_after``; ``distal`` is the (kappa, phi) of the segment distal to it
        (None: the target, or not known, as in OMPL's goal test, which only the built-in costs
        use)."""
        inline = self.objective.inline
        if inline is not None:  # force's and length's cost_after, inline
            length_cost = inline == "length"
            n_r, n_n, c = self.edge_forces(t.n_rot, t.n_norot, 0.0 if length_cost else t.cost, p, R,
                                           kappa, phi, length)
            return Tracks(n_r, n_n, t.depth + length if length_cost else c, t.depth + length)
        n_r, n_n, e = self.edge_forces(t.n_rot, t.n_norot, 0.0, p, R, kappa, phi, length)
        cost = self.objective.cost_after(Edge(t.cost, e, kappa, phi, length, t.depth, distal, p, R))
        return Tracks(n_r, n_n, cost, t.depth + length)

    def entry_arc(self, p: np.ndarray, R: np.ndarray) -> tuple[float, float, float] | None:
        """(kappa, phi, length) of the backward arc from (p, R) to the insertion region's aim."""
        q = self.region.aim(p, R)
        return None if q is None else arc_to_point(p, R, q, self.scene.needle.kappa_max, backward=True)

    def entry_ok(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float) -> bool:
        """The final backward arc enters at an admissible angle, inside the body, collision-free."""
        p0, R0 = arc_apply(p, R, kappa, phi, -length)
        if not self.region.admits(p0, R0[:, 2]):
            return False
        return (self.region.arc_inside(p, R, kappa, phi, -length)
                and self.world.arc_free(p, R, kappa, phi, -length, self.radius))

    def connection(self, p: np.ndarray, R: np.ndarray, t: Tracks,
                   distal: tuple[float, float] | None = None) -> Connection | None:
        """The exact backward arc from (p, R) to the insertion region, if admissible and free
        (``distal``: the segment before it, as for :meth:`tracks_after`)."""
        arc = self.entry_arc(p, R)
        if arc is None:
            return None
        kappa, phi, length = arc
        if t.depth + length > self.scene.needle.max_length:
            return None
        after = self.tracks_after(t, p, R, kappa, phi, length, distal)
        if not after.cost <= self.threshold.value or not self.entry_ok(p, R, kappa, phi, length):
            return None
        return Connection(kappa, phi, length, after)

    # -- conversions ------------------------------------------------------------------------

    def path_from_control(self, path: oc.PathControl) -> NeedlePath:
        """The forward NeedlePath (base -> tip) of an OMPL solution of this problem.

        States run target -> base; the arc of control i leads from state i back to state i+1,
        which is the forward segment from state i+1 to state i with the same (kappa, phi). In
        heterogeneous tissue the segments are cut where the tissue changes and carry it.
        """
        n = path.getControlCount()
        kap, phi, ell = [], [], []
        for i in range(n - 1, -1, -1):
            c = path.getControl(i)
            kap.append(min(max(c[0], 0.0), self.scene.needle.kappa_max))
            phi.append(c[1])
            ell.append(path.getControlDuration(i))
        p, R, _ = read_state(path.getState(path.getStateCount() - 1))
        out = NeedlePath(np.array(kap), np.array(phi), np.array(ell), p, R)
        return out if self.tissue is None else self.tissue.split(out)

    def control_path(self, states: list[tuple[np.ndarray, np.ndarray, Tracks]],
                     controls: list[tuple[float, float, float]]) -> oc.PathControl:
        """An OMPL PathControl from numpy states (target first) and the controls between."""
        path = oc.PathControl(self.si)
        st = self.si.allocState()
        write_state(st, *states[0])
        path.append(st)
        for (p, R, t), (k, phi, ell) in zip(states[1:], controls, strict=True):
            st = self.si.allocState()
            write_state(st, p, R, t)
            c = self.si.allocControl()
            c[0], c[1], c[2] = float(k), float(phi), float(ell)
            path.append(st, c, float(ell))
        return path

    def control_path_of(self, path: NeedlePath) -> oc.PathControl:
        """The OMPL PathControl (target first, tracks in every state) of a forward plan."""
        frames = path.frames()
        t = Tracks()
        states = [(frames[-1][0], frames[-1][1], t)]
        controls = []
        distal = None
        for i in range(path.n_segments - 1, -1, -1):
            k, phi, ell = float(path.curvature[i]), float(path.bend_angle[i]), float(path.length[i])
            t = self.tracks_after(t, *frames[i + 1], k, phi, ell, distal)
            distal = (k, phi)
            states.append((frames[i][0], frames[i][1], t))
            controls.append((k, phi, ell))
        return self.control_path(states, controls)

    def finish(self, path: oc.PathControl) -> oc.PathControl:
        """Append the exact connection arc to an OMPL path that ends in the goal region."""
        p, R, t = read_state(path.getState(path.getStateCount() - 1))
        if self.region.distance(p) <= 1e-9:
            return path
        n = path.getControlCount()
        last = None if n == 0 else (path.getControl(n - 1)[0], path.getControl(n - 1)[1])
        conn = self.connection(p, R, t, last)
        if conn is None:
            return path
        out = oc.PathControl(path)
        st = self.si.allocState()
        p1, R1 = arc_apply(p, R, conn.kappa, conn.phi, -conn.length)
        write_state(st, p1, R1, conn.tracks)
        c = self.si.allocControl()
        c[0], c[1], c[2] = conn.kappa, conn.phi, conn.length
        out.append(st, c, conn.length)
        return out


def path_cost_value(path: oc.PathControl) -> float:
    """Cost-to-come stored in the last state: the objective's cost of the path so far."""
    return float(path.getState(path.getStateCount() - 1)[1][COST])


def _validity_checker(problem: NeedleProblem):
    """Bounds, collision (tube radius + margin), max insertion length, cost <= c_max."""
    low, high = problem.scene.bounds_low, problem.scene.bounds_high
    world, radius = problem.world, problem.radius + SAFETY_MARGIN
    max_len, threshold = problem.scene.needle.max_length, problem.threshold
    region = problem.region

    def is_valid(state) -> bool:
        se3, rv = state[0], state[1]
        x, y, z = se3.getX(), se3.getY(), se3.getZ()
        if not (low[0] <= x <= high[0] and low[1] <= y <= high[1] and low[2] <= z <= high[2]):
            return False
        if not region.inside((x, y, z)):
            return False
        if rv[DEPTH] > max_len or not rv[COST] <= threshold.value:
            return False
        return bool(world.clearance(np.array([[x, y, z]]))[0] > radius)

    return is_valid


class InsertionGoal(ob.GoalRegion):
    """The insertion site as a goal region (see the module docstring)."""

    def __init__(self, si: oc.SpaceInformation, problem: NeedleProblem) -> None:
        super().__init__(si)
        self._problem = weakref.proxy(problem)
        self.setThreshold(problem.scene.insertion_tolerance)

    def distanceGoal(self, state) -> float:
        p, R, t = read_state(state)
        region = self._problem.region
        d = region.distance(p)
        if d <= region.tolerance and region.admits(p, R[:, 2]):
            return d
        return 0.0 if self._problem.connection(p, R, t) is not None else max(d, 2 * region.tolerance)
