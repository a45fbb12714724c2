"""Several search trees in parallel processes that share the cost threshold c_max.

Tree 0 runs in the calling process; trees 1..N-1 run in processes forked from it once the
problem is set up (so each starts with the collision world, the compiled kernels and the
planner's setup in memory, at no cost). Every tree runs Algorithm 1 around its own RG-RRT
(its own seed) in slices of RG-RRT iterations, and at the end of every slice hands its new
plans to tree 0 and lowers its threshold to the cheapest cost of any tree, so any tree's
solution prunes all. With a budget in iterations the trees meet at every slice (bulk
synchronous: tree 0 answers each with the cheapest cost once all have reported), so the same
seed and thread count give the same plan; with a budget in seconds the cheapest cost is a
number in shared memory that each tree lowers and reads at its slice ends, and no tree ever
waits for another.

With refinement the last child is the pool's polisher instead (:mod:`needle_ompl.driver.polisher`):
it searches nothing and refines the cheapest plan of any tree round after round, on its own
core, while the trees search without polishing between their slices. With a budget in
seconds each search tree puts every plan it accepts into a :class:`PlanSlot` in shared memory
that the polisher reads between its rounds; in lockstep the polisher is answered with the
cheapest plan at every meeting (and polishes it during the next slice).

Messages through one pipe per child: first the start of the budget (tree 0's perf_counter
time, so the children's setup is not part of it), then ``("slice", entries, paths)`` answered by
``(best cost, stop)`` (the polisher's by ``(best cost, stop, best plan)``); ``("done", entries,
paths, summary)`` when a tree's budget ends; and ``("error", text)`` if a child fails (tree 0
raises it).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import pickle
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..path import NeedlePath


@dataclass
class Improvement:
    """One plan a tree reported: which tree, its trace entry, the plan."""

    tree: int
    entry: Any
    path: NeedlePath


SLOT_BYTES = 1 << 20
"""Room for one pickled plan in a :class:`PlanSlot` (a plan of some 30 segments takes 2 kB)."""


@dataclass
class PlanSlot:
    """The cheapest plan any search tree has put here: pickled into shared memory made before
    the fork, with its cost and a version that every write raises. Writers never wait for
    the reader (the lock is held for a copy)."""

    data: Any
    head: Any
    lock: Any

    @classmethod
    def make(cls) -> PlanSlot:
        ctx = mp.get_context("fork")
        head = ctx.RawArray("d", 3)  # version, cost, size in bytes
        head[1] = math.inf
        return cls(ctx.RawArray("B", SLOT_BYTES), head, ctx.Lock())

    def put(self, path: NeedlePath, cost: float) -> None:
        """Hold ``path`` if it is cheaper than the plan held."""
        if not cost < self.head[1]:
            return
        blob = pickle.dumps((path, cost), protocol=pickle.HIGHEST_PROTOCOL)
        if len(blob) > SLOT_BYTES:
            raise RuntimeError(f"a plan of {len(blob)} bytes does not fit the polisher's slot")
        with self.lock:
            if cost < self.head[1]:
                memoryview(self.data).cast("B")[:len(blob)] = blob
                self.head[0] += 1
                self.head[1] = cost
                self.head[2] = len(blob)

    def take(self, version: float) -> tuple[float, tuple[NeedlePath, float] | None]:
        """The slot's version and, if it is not ``version``, the plan and cost held."""
        if self.head[0] == version:
            return version, None
        with self.lock:
            version, size = self.head[0], int(self.head[2])
            blob = bytes(memoryview(self.data).cast("B")[:size])
        return version, pickle.loads(blob)


@dataclass
class Shared:
    """What every tree reads and writes without waiting (a budget in seconds): the cheapest cost
    of any tree so far, tree 0's stop signal and the polisher's slot, in shared memory made
    before the fork."""

    cost: Any
    stop: Any
    lock: Any
    slot: PlanSlot

    @classmethod
    def make(cls) -> Shared:
        ctx = mp.get_context("fork")
        return cls(ctx.RawValue("d", math.inf), ctx.RawValue("b", 0), ctx.Lock(), PlanSlot.make())

    def offer(self, cost: float) -> float:
        """Lower the shared cost to ``cost`` if cheaper; the shared cost."""
        with self.lock:
            if cost < self.cost.value:
                self.cost.value = cost
            return self.cost.value


@dataclass
class TreeLink:
    """A child tree's end of its pipe (and of the shared memory)."""

    conn: Any
    shared: Shared
    lockstep: bool
    stop: bool = False
    plan: NeedlePath | None = None
    """The polisher's: the cheapest plan of any tree at the last meeting (lockstep)."""

    def start(self) -> float:
        """Wait for tree 0's start of the budget (perf_counter seconds, one clock for all)."""
        return self.conn.recv()

    def barrier(self, entries: list, paths: list[NeedlePath]) -> float:
        """Hand over this slice's improvements; the cheapest cost of any tree. In lockstep
        (a budget in iterations) wait for tree 0's answer; else take the shared cost now."""
        self.conn.send(("slice", entries, paths))
        if self.lockstep:
            best, stop, *plan = self.conn.recv()
            self.stop = self.stop or stop
            self.plan = plan[0] if plan else None
            return best
        self.stop = self.stop or bool(self.shared.stop.value)
        return self.shared.offer(min((e.objective_cost for e in entries), default=math.inf))

    def done(self, entries: list, paths: list[NeedlePath], summary: dict[str, Any]) -> None:
        self.conn.send(("done", entries, paths, summary))


@dataclass
class TreePool:
    """Tree 0's view of the child trees: their pipes, what they reported, who is still running."""

    conns: list[Any]
    pids: list[int]
    shared: Shared
    lockstep: bool
    polisher: int | None = None
    """The polisher's index in ``conns`` (None: no polisher)."""
    improvements: list[Improvement] = field(default_factory=list)
    summaries: dict[int, dict[str, Any]] = field(default_factory=dict)
    live: list[int] = field(default_factory=list)

    @classmethod
    def fork(cls, children: int, run_child: Callable[[int, TreeLink], dict[str, Any]],
             lockstep: bool, polisher: bool = False) -> TreePool:
        """Fork ``children`` processes; child k (1-based) runs ``run_child(k, link)`` and
        reports its end by ``link.done``, then exits. ``lockstep``: the trees meet at every
        slice (a budget in iterations: one plan per seed); else they share the cheapest cost
        through shared memory and never wait for each other. ``polisher``: the last child is
        the polisher (it is answered with the cheapest plan too)."""
        ctx = mp.get_context("fork")
        shared = Shared.make()
        conns, pids = [], []
        for k in range(1, children + 1):
            parent_end, child_end = ctx.Pipe()
            pid = os.fork()
            if pid == 0:  # the child: run, report, leave without running the parent's exit code
                parent_end.close()
                code = 0
                try:
                    run_child(k, TreeLink(child_end, shared, lockstep))
                except BaseException:  # noqa: BLE001 - anything a child meets goes to tree 0
                    code = 1
                    with contextlib.suppress(OSError):
                        child_end.send(("error", traceback.format_exc()))
                finally:
                    os._exit(code)
            child_end.close()
            conns.append(parent_end)
            pids.append(pid)
        return cls(conns, pids, shared, lockstep, children - 1 if polisher else None,
                   live=list(range(len(conns))))

    def start(self, t0: float) -> None:
        """Start every child's budget at tree 0's ``t0``."""
        for c in self.conns:
            c.send(t0)

    def best_cost(self) -> float:
        return min((i.entry.objective_cost for i in self.improvements), default=math.inf)

    def best_path(self) -> NeedlePath | None:
        """The plan of the cheapest improvement (the first of equals; None: none yet)."""
        best = min(self.improvements, key=lambda i: i.entry.objective_cost, default=None)
        return None if best is None else best.path

    def _record(self, tree: int, entries: list, paths: list[NeedlePath]) -> None:
        self.improvements += [Improvement(tree, e, p) for e, p in zip(entries, paths, strict=True)]

    def _receive(self, c: int) -> bool:
        """One message of child c recorded; whether it waits for an answer (a lockstep slice)."""
        try:
            msg = self.conns[c].recv()
        except EOFError:
            self.live.remove(c)
            raise RuntimeError(f"search tree {c + 1} ended without reporting") from None
        if msg[0] == "error":
            self.live.remove(c)
            raise RuntimeError(f"search tree {c + 1} failed:\n{msg[1]}")
        self._record(c + 1, msg[1], msg[2])
        if msg[0] == "done":
            self.summaries[c + 1] = msg[3]
            self.live.remove(c)
            return False
        return self.lockstep

    def _round(self, stop: bool) -> None:
        """Lockstep: one message from every live child, then the answer to each waiting one.
        Else: every message that has arrived."""
        waiting = []
        for c in list(self.live):
            if self.lockstep:
                if self._receive(c):
                    waiting.append(c)
            else:
                while c in self.live and self.conns[c].poll():
                    self._receive(c)
        best = self.best_cost()
        for c in waiting:
            self.conns[c].send((best, stop, self.best_path()) if c == self.polisher else (best, stop))

    def barrier(self, entries: list, paths: list[NeedlePath]) -> float:
        """Tree 0 at the end of a slice: its own improvements, the children's; the cheapest
        cost of any tree."""
        self._record(0, entries, paths)
        self._round(False)
        if self.lockstep:
            return self.best_cost()
        return self.shared.offer(self.best_cost())

    def finish(self, entries: list, paths: list[NeedlePath]) -> None:
        """Tree 0's budget is over: its last improvements, then (telling the children to stop)
        every child's messages until each has reported its end; the children are reaped."""
        self._record(0, entries, paths)
        self.shared.stop.value = 1
        try:
            while self.live:
                if self.lockstep:
                    self._round(True)
                else:
                    for c in list(self.live):
                        self._receive(c)
        finally:
            for c in self.conns:
                c.close()
            for pid in self.pids:
                os.waitpid(pid, 0)

    def kill(self) -> None:
        """Stop every child now (tree 0 failed)."""
        import signal

        for pid in self.pids:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


def merged(improvements: list[Improvement]) -> list[Improvement]:
    """Every tree's improvements in the order found (time, then tree), keeping each that is
    cheaper than all before it (or as cheap and shorter): the search's improvements as one."""
    out: list[Improvement] = []
    for i in sorted(improvements, key=lambda i: (i.entry.time, i.tree)):
        if not out or i.entry.objective_cost < out[-1].entry.objective_cost or (
                i.entry.objective_cost <= out[-1].entry.objective_cost
                and i.path.total_length < out[-1].path.total_length):
            out.append(i)
    return out
