"""Backward reachability-guided RRT (RG-RRT) as an OMPL planner.

The tree grows from the target pose (OMPL's start) toward the insertion site (OMPL's goal).
Each iteration samples a workspace point (the insertion site with probability ``goal_bias``);
the candidates are the nodes from which one backward arc with kappa <= kappa_max reaches that
point, and the nearest is the one whose arc is shortest. The tree extends along that arc by at
most ``step`` mm; a goal sample that is reachable and free is connected exactly, ending the
search. Edges are collision-checked every <= 0.5 mm, the force tracks advance in O(1) per edge
(:func:`needle_ompl.force.edge_step`; once per constant piece in heterogeneous tissue), the
cost-to-come of every edge comes from the objective's ``cost_after`` (the built-in force or
length, or a cost plugin: :mod:`needle_ompl.objective`), and an edge whose cost-to-come would
exceed the current threshold c_max is pruned (nodes above c_max are never extended). After
``iteration_limit`` iterations without a solution the tree restarts from the root with the
limit raised by 5 %.

With a free target direction, node 0 stands for the target in any direction (or any within the
scene's target cone): when it is the
nearest node of a sample, a root aimed along the straight line from the sample is planted and
the tree grows from it (so the last piece of a plan may arrive from anywhere); every goal
sample on a patch or the skin is first tried as a straight needle from the target (no shaft
force at all).

On a skin scene the workspace samples are drawn in the body within max_length of the target
(rejection from the bounds' box), after a first solution half of them about its path (points
along it spread by :data:`FOCUS_SD`): the skin offers entries everywhere, and the search spends
its samples where the best way in so far runs. Elsewhere samples are uniform in the bounds.

The tree stays in numpy arrays (:mod:`rgrrt_tree`); OMPL states exist only for the solution.
Successive ``solve`` calls (the bottleneck driver lowering c_max) keep the tree: nodes above
the new threshold simply stop being candidates.
"""

from __future__ import annotations

import time
import weakref

import numpy as np
from ompl import base as ob
from ompl import util as ou

from needle_ompl.force import UNSTARTED, edge_step
from needle_ompl.geometry import frame_from_direction
from needle_ompl.objective import Edge
from needle_ompl.problem import NeedleProblem
from needle_ompl.space import Tracks
from needle_ompl.world.collision import CHECK_SPACING

from .rgrrt_tree import Tree, backward_arc, nearest_reachable

DEFAULT_STEP = 10.0
"""Longest extension (mm) toward a sampled point."""
DEFAULT_GOAL_BIAS = 0.1
DEFAULT_ITERATION_LIMIT = 10_000
RESTART_GROWTH = 1.05
FOCUS_SD = 10.0
"""mm: on a skin scene, the spread about the last solution's path of half the workspace samples."""
_BATCH = 256
"""Samples drawn at a time (one batch per termination check; small, so a first solution is cheap)."""


class RGRRT(ob.Planner):
    """Backward RG-RRT carrying the force tracks n_rot, n_norot in every node."""

    def __init__(self, si, problem: NeedleProblem, *, step: float = DEFAULT_STEP,
                 goal_bias: float = DEFAULT_GOAL_BIAS, iteration_limit: int = DEFAULT_ITERATION_LIMIT,
                 seed: int | None = None, connect_every_node: bool = True, name: str = "RGRRT") -> None:
        super().__init__(si, name)
        self.problem = weakref.proxy(problem)
        self.step = float(step)
        self.goal_bias = float(goal_bias)
        self.initial_limit = int(iteration_limit)
        self.seed = seed
        self.connect_every_node = bool(connect_every_node)
        self.stats = {"iterations": 0, "restarts": 0, "nodes": 0, "solve_time": 0.0}
        self._rng: np.random.Generator | None = None
        self._reset_search()

    # -- OMPL interface -------------------------------------------------------------------

    def setup(self) -> None:
        """Plant the root and run the search kernels once on it (nearest reachable node,
        backward arc; the world's checks are loaded by the driver's NeedleProblem.warm), so
        they are loaded before the first solve."""
        super().setup()
        if self.tree.n == 0:
            self._add_root()
        t = self.tree
        prob = self.problem
        q = t.pos[0] - t.rot[0][:, 2]
        nearest_reachable(q, t.pos, t.rot, t.key, t.depth, t.n, prob.threshold.value,
                          prob.scene.needle.kappa_max, prob.scene.needle.max_length,
                          prob.free_target_direction, *prob.target_cone)
        backward_arc(t.pos[0], t.rot[0], 0.0, 0.0, 1e-3)

    def clear(self) -> None:
        super().clear()
        self._rng = None
        self.stats = {"iterations": 0, "restarts": 0, "nodes": 0, "solve_time": 0.0}
        self._reset_search()

    def solve(self, ptc) -> ob.PlannerStatus:
        """Search until a solution within the threshold is found or ``ptc`` says stop."""
        t0 = time.perf_counter()
        if self._rng is None:
            seed = self.seed if self.seed is not None else ou.RNG().uniformInt(0, 2**31 - 1)
            self._rng = np.random.default_rng(seed)
        if self.tree.n == 0:
            self._add_root()
        found = self._search(ptc)
        self.stats["solve_time"] += time.perf_counter() - t0
        self.stats["nodes"] = self.tree.n
        if found is None:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        path = self.problem.control_path(*found)
        self.getProblemDefinition().addSolutionPath(path, False, 0.0, self.getName())
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)

    # -- search ---------------------------------------------------------------------------

    def _reset_search(self) -> None:
        self.tree = Tree()
        self.limit = float(self.initial_limit)
        self.attempt_iterations = 0
        self._samples = np.empty((0, 3))
        self._coins = np.empty(0)
        self._k = 0
        self._focus: np.ndarray | None = None

    def _add_root(self) -> None:
        s = self.problem.scene
        self.tree.add(s.target, self.problem.target_rotation, UNSTARTED, UNSTARTED, 0.0, 0.0, 0.0,
                      -1, 0.0, 0.0, 0.0)

    def _plant_root(self, q: np.ndarray) -> int:
        """A root at the target whose direction points away from q (free target direction)."""
        s = self.problem.scene
        return self.tree.add(s.target, frame_from_direction(s.target - q), UNSTARTED, UNSTARTED, 0.0, 0.0,
                             0.0, -1, 0.0, 0.0, 0.0)

    def _restart(self) -> None:
        limit = self.limit * RESTART_GROWTH
        self.stats["restarts"] += 1
        self.tree = Tree()
        self._add_root()
        self.limit = limit
        self.attempt_iterations = 0

    def _draw(self) -> None:
        """A batch of workspace samples, uniform in the bounds; on a skin scene uniform in the
        part of the body within max_length of the target (the only places a needle can be)."""
        s = self.problem.scene
        lo, hi = s.bounds_low, s.bounds_high
        if s.skin is None:
            self._samples = lo + (hi - lo) * self._rng.random((_BATCH, 3))
        else:
            kept: list[np.ndarray] = []
            count = 0
            while count < _BATCH:
                x = lo + (hi - lo) * self._rng.random((4 * _BATCH, 3))
                if self._focus is not None and self._focus.shape[0] > 1:  # half about the last path
                    f = self._focus
                    a = self._rng.integers(f.shape[0] - 1, size=2 * _BATCH)
                    u = self._rng.random((2 * _BATCH, 1))
                    x[: 2 * _BATCH] = (f[a] + u * (f[a + 1] - f[a])
                                       + FOCUS_SD * self._rng.normal(size=(2 * _BATCH, 3)))
                x = x[np.all((x >= lo) & (x <= hi), axis=1)]
                x = x[np.linalg.norm(x - s.target, axis=1) <= s.needle.max_length]
                x = x[s.skin.depth.clearance(x) >= 0.0]
                kept.append(x)
                count += x.shape[0]
            self._samples = self._rng.permutation(np.concatenate(kept))[:_BATCH]
        self._coins = self._rng.random(_BATCH)
        self._k = 0

    def _search(self, ptc):
        prob = self.problem
        scene = prob.scene
        P = prob.params
        kmax, max_len = scene.needle.kappa_max, scene.needle.max_length
        low, high = scene.bounds_low, scene.bounds_high
        region = prob.region
        radius = prob.radius
        world = prob.world
        consts = (kmax, P.F_p_rot, P.F_p_norot, P.mu_rot, P.mu_norot, P.f_c, P.is_single)
        step, bias = self.step, self.goal_bias
        free_root = prob.free_target_direction
        cone = prob.target_cone
        while True:
            if self.attempt_iterations >= self.limit:  # before the next batch: a run that ends
                self._restart()  # here keeps the tree it grew (what --tree shows)
            threshold = prob.threshold.value
            for _ in range(256):
                if self._k >= self._samples.shape[0]:
                    self._draw()
                k = self._k
                self._k += 1
                self.stats["iterations"] += 1
                self.attempt_iterations += 1
                to_goal = self._coins[k] < bias
                q = region.sample(self._rng) if to_goal else self._samples[k]
                if to_goal and free_root and region.is_patch:  # a point: one line, tried below
                    j = self._straight(q, threshold, consts)
                    if j >= 0:
                        self.attempt_iterations = 0
                        return self._solution(j)
                t = self.tree
                i, kappa, phi, L = nearest_reachable(q, t.pos, t.rot, t.key, t.depth, t.n, threshold,
                                                     kmax, max_len, free_root, *cone)
                if i < 0:
                    continue
                if free_root and i == 0:
                    i = self._plant_root(q)
                connect = to_goal
                ell = L if connect else min(L, step)
                if connect and not self._connection_ok(i, kappa, phi, L):
                    connect = False
                    ell = min(L, step)
                n_r, n_n, fcost, key = self._edge(i, kappa, phi, ell, consts)
                depth = t.depth[i] + ell
                if not key <= threshold:
                    continue
                p2, R2 = backward_arc(t.pos[i], t.rot[i], kappa, phi, ell)
                if not connect:
                    if np.any(p2 < low) or np.any(p2 > high) or not region.inside(p2):
                        continue
                    if not world.arc_free(t.pos[i], t.rot[i], kappa, phi, -ell, radius, CHECK_SPACING):
                        continue
                j = t.add(p2, R2, n_r, n_n, fcost, key, depth, i, kappa, phi, ell)
                if not connect and self.connect_every_node:
                    j = self._try_connect(j, threshold, consts)
                    connect = j >= 0
                if connect:
                    self.attempt_iterations = 0
                    return self._solution(j)
            if ptc.eval():
                return None

    def _straight(self, q: np.ndarray, threshold: float, consts) -> int:
        """A straight needle from the target back to goal sample q (free target direction: a
        root aimed from q), if admissible and within the threshold; its base node or -1."""
        prob = self.problem
        target = prob.scene.target
        L = float(np.linalg.norm(target - q))
        if not 0.0 < L <= prob.scene.needle.max_length:
            return -1
        axis, cos_max = prob.target_cone
        if float(axis @ (target - q)) < cos_max * L:
            return -1
        R = frame_from_direction(target - q)
        if not prob.entry_ok(target, R, 0.0, 0.0, L):
            return -1
        i = self._plant_root(q)
        n_r, n_n, fcost, key = self._edge(i, 0.0, 0.0, L, consts)
        if not key <= threshold:
            return -1
        p2, R2 = backward_arc(target, R, 0.0, 0.0, L)
        return self.tree.add(p2, R2, n_r, n_n, fcost, key, L, i, 0.0, 0.0, L)

    def _try_connect(self, i: int, threshold: float, consts) -> int:
        """Add the exact arc from node i to the insertion region if admissible; its index or -1."""
        t = self.tree
        prob = self.problem
        arc = prob.entry_arc(t.pos[i], t.rot[i])
        if arc is None or t.depth[i] + arc[2] > prob.scene.needle.max_length:
            return -1
        kappa, phi, L = arc
        n_r, n_n, fcost, key = self._edge(i, kappa, phi, L, consts)
        depth = t.depth[i] + L
        if not key <= threshold or not self._connection_ok(i, kappa, phi, L):
            return -1
        p2, R2 = backward_arc(t.pos[i], t.rot[i], kappa, phi, L)
        return t.add(p2, R2, n_r, n_n, fcost, key, depth, i, kappa, phi, L)

    def _edge(self, i: int, kappa: float, phi: float, ell: float, consts
              ) -> tuple[float, float, float, float]:
        """Force tracks, bottleneck force and cost-to-come (the objective's ``cost_after``)
        after the backward edge from node i: O(1) in uniform tissue."""
        t = self.tree
        prob = self.problem
        tissue = prob.tissue
        inline = prob.objective.inline
        if inline is not None:  # force's and length's cost_after (SearchObjective.inline)
            if tissue is None:
                n_r, n_n, f = edge_step(t.n_rot[i], t.n_norot[i], t.force[i], kappa, ell, *consts)
            else:
                n_r, n_n, f = tissue.edge_step(t.n_rot[i], t.n_norot[i], t.force[i], t.pos[i], t.rot[i],
                                               kappa, phi, ell)
            return n_r, n_n, f, (t.depth[i] + ell if inline == "length" else f)
        if tissue is None:
            n_r, n_n, e = edge_step(t.n_rot[i], t.n_norot[i], 0.0, kappa, ell, *consts)
        else:
            n_r, n_n, e = tissue.edge_step(t.n_rot[i], t.n_norot[i], 0.0, t.pos[i], t.rot[i], kappa, phi, ell)
        distal = None if t.parent[i] < 0 else (float(t.ctrl[i, 0]), float(t.ctrl[i, 1]))
        key = prob.objective.cost_after(
            Edge(float(t.key[i]), e, kappa, phi, ell, float(t.depth[i]), distal, t.pos[i], t.rot[i]))
        return n_r, n_n, max(float(t.force[i]), e), key

    def _connection_ok(self, i: int, kappa: float, phi: float, L: float) -> bool:
        t = self.tree
        return self.problem.entry_ok(t.pos[i], t.rot[i], kappa, phi, L)

    def _solution(self, j: int):
        t = self.tree
        ids = t.branch(j)
        if self.problem.scene.skin is not None:
            self._focus = t.pos[ids].copy()
        states = [(t.pos[i].copy(), t.rot[i].copy(),
                   Tracks(t.n_rot[i], t.n_norot[i], t.key[i], t.depth[i])) for i in ids]
        controls = [tuple(t.ctrl[i]) for i in ids[1:]]
        return states, controls
