"""Force-aware replanning from the sensed tip: a backward tree from the target kept for the
whole insertion, reconnected to the tip at every replan.

The force at a point of the needle depends only on the part distal to it, so a node's tracks
(n_rot, n_norot and the bottleneck of its branch) never change while the tip advances: the tree
(:class:`needle_ompl.planners.rgrrt_tree.Tree`, rooted at the target) holds the initial plan
every ``NODE_SPACING`` mm, every completion adopted since, and the nodes grown by earlier
replans. A replan (:meth:`Replanner.replan`) connects the tip to it through a fan of first arcs
(:mod:`.connect`), costs each connection over the whole insertion (the inserted prefix as fixed
base edges, the two-track rule), and takes the cheapest collision-free one. When none exists it
grows the tree RG-RRT style toward points the tip can reach, until a connection appears or the
time is up; then the caller keeps its previous plan.

Cone: arc 1 leaves the tip exactly along its estimated tangent (a needle cannot kink); arc 2
may meet the node's tangent within ``CONE`` (0.01 rad, 0.6 deg). That kink lies at least one
arc ahead, so it is never executed as such: the next replan, ``replan_every`` mm on, connects
anew from where the needle really is. Two arcs (six parameters for the five of a position and
a tangent) can close the cone nearly exactly, so it may be small: on sphere scenes with 15 %
curvature error and 0.3 mm sensing, cones of 0.05, 0.02 and 0.01 rad gave median target errors
of 0.09, 0.04 and 0.03 mm at the same shaft force; at 0.005 rad connections get rarer and the
force rises. At the target (fixed arrival direction) the cone is ``TARGET_CONE`` (0.05 rad):
the final approach trades up to that much arrival angle for position (0.1 rad gave target
errors 10 % smaller and arrival angles twice as large, 0.03 rad errors 20 % larger).
"""

from __future__ import annotations

import copy
import math
import time

import numpy as np

from ..force import UNSTARTED
from ..path import NeedlePath
from ..planners.rgrrt_tree import Tree, backward_arc, nearest_reachable
from ..problem import NeedleProblem
from ..world.collision import CHECK_SPACING
from .arcs import Arc, arc_apply, bend_direction, same_angle
from .connect import PrefixEnvelope, connections, with_prefix
from .sensing import trace

NO_CONE = np.zeros(3)
"""Cone axis of a nearest-node query without a free root (unused)."""
CONE = 0.01
"""rad: largest angle between arc 2's end tangent and the tangent of the node it joins."""
TARGET_CONE = 0.05
"""rad: the same at the target when the scene fixes the arrival direction."""
NODE_SPACING = 1.0
"""mm between the tree nodes placed along a plan or completion."""
FAN_LENGTHS = (2.0, 5.0, 10.0, 20.0)
"""mm: lengths of the fan's first arcs (besides none)."""
FAN_CURVATURES = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
"""Fan curvatures as fractions of the reachable kappa_max: mostly gentle, because near the base,
where the internal force is largest, every bit of curvature costs the most."""
FAN_ANGLES = 8
"""Bevel angles of the fan's curved arcs, evenly spread."""
GROW_LIMIT = 2000
"""Most tree extensions of one replan while no connection exists."""
IMPROVE = 100
"""Tree extensions after the first connection, each tried as a cheaper one (anytime). Counted in
extensions, not seconds, so a replan is the same for the same seed on any machine (as long as
``budget`` does not cut it short)."""
GROW_STEP = 5.0
"""mm: longest tree extension while growing."""
CHECKED = 64
"""Cheapest connections collision-checked per replan before giving up on them."""
EXACT_TISSUE = 8
"""Feasible connections re-costed exactly in heterogeneous tissue."""


_INITIAL: list = []
"""The last (problem, plan, initial tree) built: the runs of one plan (risk, simulate) start
from the same tree, so it is built once per process and copied."""


class Prefix:
    """The inserted shaft as the controller commanded it: per-step commanded curvature, length
    and the tissue it assumed there."""

    def __init__(self) -> None:
        self.kappa: list[float] = []
        self.length: list[float] = []
        self.tissue: list[tuple[float, float, float]] = []

    def add(self, kappa: float, length: float, tissue: tuple[float, float, float]) -> None:
        self.kappa.append(kappa)
        self.length.append(length)
        self.tissue.append(tissue)

    @property
    def depth(self) -> float:
        return float(sum(self.length))

    def arrays(self, factor: float) -> tuple[np.ndarray, ...]:
        """(curvature, length, mu_rot, mu_norot, f_c) per step; curvature = commanded x factor."""
        t = np.array(self.tissue, float).reshape(-1, 3)
        return (factor * np.array(self.kappa, float), np.array(self.length, float),
                np.ascontiguousarray(t[:, 0]), np.ascontiguousarray(t[:, 1]), np.ascontiguousarray(t[:, 2]))


class Replanner:
    """The persistent backward tree and the replan step (see the module docstring)."""

    def __init__(self, problem: NeedleProblem, plan: NeedlePath, rng: np.random.Generator) -> None:
        self.problem = problem
        self.rng = rng
        self.params = problem.params
        s = problem.scene
        self.kappa_max = s.needle.kappa_max
        self.max_length = s.needle.max_length
        self.reach = self.kappa_max
        self.free_node = 0 if s.target_direction is None else -1  # a cone: the plan's own arrival
        self.cone_cos = math.cos(CONE)
        self.target_cone_cos = math.cos(TARGET_CONE)
        last = _INITIAL[0] if _INITIAL else None
        if last is not None and last[0] is problem and last[1] is plan:
            self.tree, self.branch_k, self.grow_key = copy.deepcopy(last[2])
            return
        self.tree = Tree()
        self.branch_k = np.zeros(self.tree.pos.shape[0])
        """Per node: the largest curvature on its branch to the target."""
        self.grow_key = np.zeros(self.tree.pos.shape[0])
        """Per node: its cost-to-come if its branch bends at most ``reach``, else inf (the
        nodes a tree extension of this replan may start from)."""
        frames = plan.frames()
        p_end, R_end = frames[-1]
        root_R = R_end if problem.free_target_direction else problem.target_rotation
        self.tree.add(s.target, root_R, UNSTARTED, UNSTARTED, 0.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0)
        node = 0
        for j in range(plan.n_segments - 1, -1, -1):
            p, R = frames[j]
            node = self.add_arc(p, R, float(plan.curvature[j]), float(plan.bend_angle[j]),
                                float(plan.length[j]), node)
        self.warm()
        _INITIAL[:] = [(problem, plan, copy.deepcopy((self.tree, self.branch_k, self.grow_key)))]

    def warm(self) -> None:
        """Run every compiled kernel of a replan once (a connection from the target's own
        frame, the sensor's chain), so that loading their code never counts against a replan's
        time budget."""
        t = self.tree
        arcs, fan_p, fan_R = self.fan(t.pos[0], t.rot[0], 1.0, self.kappa_max)
        pre = PrefixEnvelope(*Prefix().arrays(1.0), self.params).arrays()
        self._connect(arcs, fan_p, fan_R, 0, 1, pre, 0.0, 1.0, self.kappa_max)
        trace(np.zeros(1), np.zeros(1), np.ones(1), 1.0, t.pos[0], t.rot[0])

    # -- tree ---------------------------------------------------------------------------

    def add_arc(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float,
                parent: int) -> int:
        """Nodes every <= NODE_SPACING mm along the forward arc from (p, R) that ends at node
        ``parent``; returns the node at (p, R). Tracks run backward from the parent's."""
        t = self.tree
        count = max(1, math.ceil(length / NODE_SPACING - 1e-9))
        du = length / count
        for k in range(count - 1, -1, -1):
            q, Q = arc_apply(p, R, kappa, phi, k * du)
            q_end, Q_end = arc_apply(q, Q, kappa, phi, du)
            tracks = self.problem.edge_forces(t.n_rot[parent], t.n_norot[parent], t.force[parent],
                                              q_end, Q_end, kappa, phi, du)
            parent = self._add(q, Q, tracks, parent, kappa, phi, du)
        return parent

    def _add(self, p: np.ndarray, R: np.ndarray, tracks: tuple[float, float, float], parent: int,
             kappa: float, phi: float, ell: float) -> int:
        """A node at (p, R) whose forward edge (kappa, phi, ell) ends at ``parent``; its index."""
        t = self.tree
        n_r, n_n, c = tracks
        depth = t.depth[parent] + ell
        j = t.add(p, R, n_r, n_n, c, depth if self.problem.length_cost else c, depth, parent, kappa, phi, ell)
        if j >= self.branch_k.size:
            self.branch_k = np.concatenate([self.branch_k, np.zeros(self.branch_k.size)])
            self.grow_key = np.concatenate([self.grow_key, np.zeros(self.grow_key.size)])
        self.branch_k[j] = max(self.branch_k[parent], kappa)
        self.grow_key[j] = t.key[j] if self.branch_k[j] <= self.reach else math.inf
        return j

    def branch_arcs(self, i: int) -> list[Arc]:
        """Forward arcs from node i to the target; continuing nodes merged into one arc."""
        t = self.tree
        out: list[Arc] = []
        prev: tuple[float, float] | None = None
        while t.parent[i] >= 0:
            k, phi, ell = (float(x) for x in t.ctrl[i])
            if prev is not None and prev[0] == k and same_angle(prev[1], phi):
                out[-1] = Arc(k, out[-1].length + ell, out[-1].bend)
            else:
                out.append(Arc(k, ell, bend_direction(t.rot[i], phi)))
            prev = (k, phi)
            i = int(t.parent[i])
        return out

    # -- replanning ---------------------------------------------------------------------

    def fan(self, p: np.ndarray, R: np.ndarray, depth_left: float, reach: float):
        """First arcs from the tip frame: none, then each length x curvature x bevel angle."""
        arcs = [(0.0, 0.0, 0.0)]
        for ell in FAN_LENGTHS:
            if ell >= depth_left:
                continue
            for frac in FAN_CURVATURES:
                angles = [0.0] if frac == 0.0 else [2 * math.pi * a / FAN_ANGLES for a in range(FAN_ANGLES)]
                arcs += [(frac * reach, phi, ell) for phi in angles]
        frames = [arc_apply(p, R, k, phi, ell) for k, phi, ell in arcs]
        return (np.array(arcs), np.array([f[0] for f in frames]), np.array([f[1] for f in frames]))

    def replan(self, p: np.ndarray, R: np.ndarray, prefix: Prefix, factor: float, budget: float,
               grow_limit: int = GROW_LIMIT) -> tuple[list[Arc], float] | None:
        """The cheapest completion from tip frame (p, R) and its cost over the whole insertion,
        or None if none is found within ``budget`` seconds and ``grow_limit`` tree extensions.
        ``factor``: the estimated ratio of
        executed to commanded curvature, so the needle reaches factor x kappa_max at most (and
        the prefix bent factor x its commanded curvature)."""
        deadline = time.perf_counter() + budget
        inserted = prefix.depth
        depth_left = self.max_length - inserted
        reach = self.reach = self.kappa_max * min(1.0, factor)
        n = self.tree.n
        self.grow_key[:n] = np.where(self.branch_k[:n] <= reach, self.tree.key[:n], math.inf)
        arcs, fan_p, fan_R = self.fan(p, R, depth_left, reach)
        pre = PrefixEnvelope(*prefix.arrays(factor), self.params).arrays()
        best = self._connect(arcs, fan_p, fan_R, 0, self.tree.n, pre, inserted, depth_left, reach)
        tries = 0
        while tries < (grow_limit if best is None else IMPROVE) and time.perf_counter() < deadline:
            tries += 1
            j = self._grow(p, R, depth_left, reach, math.inf if best is None else best[3])
            if j < 0:
                continue
            found = self._connect(arcs, fan_p, fan_R, j, j + 1, pre, inserted, depth_left, reach)
            if found is not None and (best is None or found[3] < best[3]):
                best, tries = found, tries if best is not None else 0
        if best is None:
            return None
        f, i, (k2, phi2, l2), cost = best
        k1, phi1, l1 = arcs[f]
        node = self.add_arc(fan_p[f], fan_R[f], k2, phi2, l2, i)
        if l1 > 0.0:
            node = self.add_arc(p, R, k1, phi1, l1, node)
        completion = ([Arc(k1, l1, bend_direction(R, phi1))] if l1 > 0.0 else [])
        completion.append(Arc(k2, l2, bend_direction(fan_R[f], phi2)))
        return completion + self.branch_arcs(i), cost

    def _connect(self, arcs, fan_p, fan_R, lo: int, hi: int, pre, inserted: float, depth_left: float,
                 reach: float):
        """The cheapest feasible connection to nodes lo..hi-1, or None."""
        t, P = self.tree, self.params
        fi, ni, arc2, cost = connections(  # contiguous columns: one compiled specialisation
            fan_p, fan_R, np.ascontiguousarray(arcs[:, 0]), np.ascontiguousarray(arcs[:, 2]),
            t.pos[lo:hi], t.rot[lo:hi], t.n_rot[lo:hi], t.n_norot[lo:hi], t.force[lo:hi], t.depth[lo:hi],
            self.branch_k[lo:hi], hi - lo, self.free_node - lo, self.cone_cos,
            self.target_cone_cos if lo == 0 else self.cone_cos, inserted, depth_left, reach,
            self.kappa_max, P.F_p_rot, P.F_p_norot, P.mu_rot, P.mu_norot, P.f_c, P.is_single,
            self.problem.length_cost, *pre)
        order = np.argsort(cost, kind="stable")[:CHECKED]
        free1: dict[int, bool] = {}
        found = []
        for m in order:
            f, i = int(fi[m]), int(ni[m]) + lo
            if f not in free1:
                free1[f] = self.arc_ok(fan_p[0], fan_R[0], *arcs[f]) if f else True
            if not free1[f] or not self.arc_ok(fan_p[f], fan_R[f], *arc2[m]):
                continue
            found.append((f, i, tuple(arc2[m]), float(cost[m])))
            if self.problem.tissue is None or len(found) >= EXACT_TISSUE:
                break
        if not found:
            return None
        if self.problem.tissue is not None and not self.problem.length_cost:
            found = [(f, i, a, self._exact_cost(arcs[f], fan_p[f], fan_R[f], a, i, pre))
                     for f, i, a, _ in found]
        return min(found, key=lambda c: c[3])

    def arc_ok(self, p: np.ndarray, R: np.ndarray, kappa: float, phi: float, length: float,
               radius: float | None = None) -> bool:
        """The forward arc stays in bounds, in the insertion region and ``radius`` (default:
        the planning tube's) clear of every obstacle."""
        prob = self.problem
        if length <= 0.0:
            return True
        end, _ = arc_apply(p, R, kappa, phi, length)
        return (prob.in_bounds(end) and prob.region.arc_inside(p, R, kappa, phi, length)
                and prob.world.arc_free(p, R, kappa, phi, length,
                                        prob.radius if radius is None else radius, CHECK_SPACING))

    def _exact_cost(self, arc1, p_m, R_m, arc2, i: int, pre) -> float:
        """Whole-insertion cost of a connection with the tissue each arc crosses."""
        t, prob = self.tree, self.problem
        k2, phi2, l2 = arc2
        q, Q = arc_apply(p_m, R_m, k2, phi2, l2)
        n_r, n_n, c = prob.edge_forces(t.n_rot[i], t.n_norot[i], t.force[i], q, Q, k2, phi2, l2)
        k1, phi1, l1 = (float(x) for x in arc1)
        if l1 > 0.0:
            n_r, n_n, c = prob.edge_forces(n_r, n_n, c, p_m, R_m, k1, phi1, l1)
        return with_prefix(n_r, n_n, c, *pre)

    def _grow(self, p: np.ndarray, R: np.ndarray, depth_left: float, reach: float, key_max: float) -> int:
        """One RG-RRT extension toward a point the tip can reach, from nodes whose cost-to-come
        is below ``key_max``; the new node or -1."""
        t, prob = self.tree, self.problem
        ell = self.rng.uniform(2.0, max(2.0, min(40.0, depth_left)))
        q, _ = arc_apply(p, R, self.rng.uniform(0.0, reach), self.rng.uniform(-math.pi, math.pi), ell)
        i, kappa, phi, L = nearest_reachable(q, t.pos, t.rot, self.grow_key, t.depth, t.n,
                                             min(key_max, 1e300), reach, depth_left, False, NO_CONE, -2.0)
        if i < 0:
            return -1
        ell = min(L, GROW_STEP)
        p2, R2 = backward_arc(t.pos[i], t.rot[i], kappa, phi, ell)
        if not (prob.in_bounds(p2) and prob.region.inside(p2)
                and prob.world.arc_free(t.pos[i], t.rot[i], kappa, phi, -ell, prob.radius, CHECK_SPACING)):
            return -1
        tracks = prob.edge_forces(t.n_rot[i], t.n_norot[i], t.force[i], t.pos[i], t.rot[i], kappa, phi, ell)
        return self._add(p2, R2, tracks, i, kappa, phi, ell)

